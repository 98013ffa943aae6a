"""Detection latency benchmarks: ``ldvrl-bench detect`` and the paper's Figs. 13 and 14, split by job.

* ``config``: what one row is (``DetectConfig``, ``Timing``) and its detector, built through THE registry
  (``ldvrl_runtime.detectors.registry``) with generated model files from the cache;
* ``timing``: the timing loops (one frame per call, warm-up discarded, interleaved rounds);
* ``plan``: the paper-comparison plan (``detect --compare``) and its ratio claims;
* ``report``: tables, samples CSV, summary and charts;
* ``parity``: OpenCV DNN vs ONNX Runtime agreement on the same weights.

Method (the field's practice, MLPerf SingleStream style): frames are the recorded simulator sample
(``datasets/sim_sample.npz``), fed one at a time, cycling; each timed call is a whole
``Detector.detect(frame)``; p50/p90/p99/mean are reported (p90 is MLPerf's SingleStream metric) and every
sample is kept; every result goes through ``result_record`` (machine, versions, seed, config, load average).

Model weights are seeded and untrained (``"trained": false``): latency does not depend on the weight
values, but the boxes they produce mean nothing.
"""

from ldvrl_bench.bench.detect.config import (
    BACKENDS,
    INPUTS,
    METHODS,
    DetectConfig,
    Timing,
    build_row_detector,
    model_files_for,
    sample_target_id,
)
from ldvrl_bench.bench.detect.parity import parity_report
from ldvrl_bench.bench.detect.plan import FIG14_ROUNDS, SWEEP_SIZES, compare_configs, compare_ratios, run_compare
from ldvrl_bench.bench.detect.report import SUMMARY_COLUMNS, write_charts, write_tables
from ldvrl_bench.bench.detect.timing import (
    DETECTION_CHECK_FRAMES,
    detect_record,
    run_detect,
    run_detect_interleaved,
    time_detector,
)

__all__ = ["BACKENDS", "DETECTION_CHECK_FRAMES", "FIG14_ROUNDS", "INPUTS", "METHODS", "SUMMARY_COLUMNS",
           "SWEEP_SIZES", "DetectConfig", "Timing", "build_row_detector", "compare_configs", "compare_ratios",
           "detect_record", "model_files_for", "parity_report", "run_compare", "run_detect", "run_detect_interleaved",
           "sample_target_id", "time_detector", "write_charts", "write_tables"]
