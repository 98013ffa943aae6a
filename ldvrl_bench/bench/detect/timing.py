"""Timing loops of the detection benchmarks (MLPerf SingleStream style, one frame per call).

* Frames are the recorded simulator sample, fed one at a time in order, cycling; each timed call is a
  whole ``Detector.detect(frame)``: pre-processing (letterbox, normalisation), the network, decoding,
  NMS and mapping the box back, i.e. "the processing time required to detect an object and return the
  bounding box from a single image" (paper section 5).
* Warm-up calls are made and discarded (the first ``forward()`` is never timed), then calls are timed one
  by one with ``ldvrl_runtime.timing.time_callable`` (THE timing harness) until both a minimum count and a
  minimum time are reached.
* The thread count is fixed and reported for every row; the load average before and after is recorded
  (the machine may be shared).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from typing import Any

import numpy as np

from ldvrl_bench.bench.detect.config import DetectConfig, Timing, build_row_detector
from ldvrl_bench.bench.frames_sample import FrameSample, load_sample
from ldvrl_runtime.detectors.base import Detector
from ldvrl_runtime.provenance import result_record
from ldvrl_runtime.timing import TimingResult, time_callable

#: Frames on which ``run_detect`` counts detections (after timing, untimed).
DETECTION_CHECK_FRAMES = 16


def _loadavg() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        return None



def time_detector(detector: Detector, frames: Sequence[np.ndarray], timing: Timing) -> TimingResult:
    """Time ``detector.detect`` one frame at a time, cycling through ``frames``.

    Args:
        detector: the detector.
        frames: frames of its input kind.
        timing: warm-up and stopping rule.

    Returns:
        The TimingResult (every sample kept).
    """
    if not frames:
        raise ValueError("no frames to time")
    return time_callable(_detect_next(detector, itertools.cycle(frames).__next__), warmup=timing.warmup,
                         min_runs=timing.min_runs, min_time_s=timing.min_time_s, max_runs=timing.max_runs)


def _detect_next(detector: Detector, next_frame: Callable[[], np.ndarray]) -> Callable[[], object]:
    """One timed call: detect on the next frame (a closure per detector, bound now, not at call time)."""
    detect = detector.detect
    return lambda: detect(next_frame())


def run_detect(cfg: DetectConfig, timing: Timing | None = None, sample: FrameSample | None = None,
               generated_dir: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """Benchmark one configuration.

    Args:
        cfg: what to run.
        timing: warm-up and stopping rule (default ``Timing()``).
        sample: frames (default: load ``cfg.sample``).
        generated_dir: where generated model files go.

    Returns:
        A result row: the label, the config, the detector's settings, the timing summary (with all
        samples), the detection rate on the sample, and the load average.
    """
    return run_detect_interleaved([cfg], timing, sample, generated_dir, rounds=1)[0]


def run_detect_interleaved(cfgs: Sequence[DetectConfig], timing: Timing | None = None,
                           sample: FrameSample | None = None, generated_dir: str | os.PathLike[str] | None = None,
                           rounds: int = 10) -> list[dict[str, Any]]:
    """Benchmark configurations in alternating rounds, so that they share the machine's state.

    With ``rounds > 1`` each configuration is timed in ``rounds`` chunks, A B A B ..., each chunk by
    ``time_callable`` with one untimed warm-up call (after switching models the caches are cold), and
    the chunks' samples are pooled. On a shared machine whose load drifts, this turns a comparison of
    two back-to-back runs into a paired one (used for Fig. 14, where the difference is small).

    Args:
        cfgs: the configurations.
        timing: warm-up (done once per configuration, before the rounds) and totals of timed calls
            and time per configuration, split evenly over the rounds.
        sample: frames (default: load the first config's sample).
        generated_dir: where generated model files go.
        rounds: number of alternating rounds (1 = one run per configuration).

    Returns:
        One result row per configuration (see ``run_detect``), with ``rounds`` recorded.
    """
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    timing = timing or Timing()
    sample = sample if sample is not None else load_sample(cfgs[0].sample)
    prepared = []
    for cfg in cfgs:
        detector = build_row_detector(cfg, sample, generated_dir)
        kind = detector.input_kind.value
        frames = sample.frames(kind)[: cfg.frames] if cfg.frames else sample.frames(kind)
        prepared.append((cfg, detector, frames, itertools.cycle(frames).__next__))
    load_before = _loadavg()
    samples: list[list[float]] = [[] for _ in prepared]
    if rounds == 1:
        for k, (_, detector, frames, _) in enumerate(prepared):
            samples[k] = time_detector(detector, frames, timing).samples_ms
    else:
        for _, detector, _, next_frame in prepared:  # the first forward() is never timed
            for _ in range(timing.warmup):
                detector.detect(next_frame())
        chunk = replace(timing, warmup=1, min_runs=max(1, -(-timing.min_runs // rounds)),
                        min_time_s=timing.min_time_s / rounds,
                        max_runs=None if timing.max_runs is None else max(1, timing.max_runs // rounds))
        for _ in range(rounds):
            for k, (_, detector, _, next_frame) in enumerate(prepared):
                res = time_callable(_detect_next(detector, next_frame), warmup=chunk.warmup,
                                    min_runs=chunk.min_runs, min_time_s=chunk.min_time_s, max_runs=chunk.max_runs)
                samples[k].extend(res.samples_ms)
    load_after = _loadavg()
    rows = []
    for (cfg, detector, frames, _), smp in zip(prepared, samples, strict=True):
        result = TimingResult(samples_ms=smp, warmup=timing.warmup)
        # Detection rate, untimed, on a bounded number of frames (96 YOLOv4 calls at 416x416 take ~2 min).
        checked = frames[:DETECTION_CHECK_FRAMES]
        found = sum(detector.detect(f) is not None for f in checked)
        yolo_cfg = getattr(detector, "cfg", None)
        gmacs = None if yolo_cfg is None else yolo_cfg.conv_macs(cfg.size[0], cfg.size[1]) / 1e9
        kind = detector.input_kind.value
        rows.append({"label": cfg.label, "method": cfg.method, "input": kind,
                     "size": None if not cfg.is_yolo else f"{cfg.size[0]}x{cfg.size[1]}",
                     "backend": "numpy" if not cfg.is_yolo else cfg.backend,
                     "threads": None if not cfg.is_yolo else cfg.threads,
                     "gmacs": gmacs, "timed_frames": len(frames), "frames": len(checked), "detected_frames": found,
                     "config": cfg.to_dict(), "detector": detector.describe(), "timing": asdict(timing),
                     "rounds": rounds, "loadavg_before": load_before, "loadavg_after": load_after,
                     **result.summary()})
    return rows


def detect_record(cfg: DetectConfig, row: dict[str, Any]) -> dict[str, Any]:
    """The ``detect --json`` object: the result envelope plus the headline fields at top level."""
    record = result_record("detect", row, config=cfg.to_dict(), seed=cfg.seed)
    headline = {k: row[k] for k in ("p50_ms", "p90_ms", "p99_ms", "mean_ms", "n", "throughput_per_s", "method",
                                    "input", "size", "backend", "threads")}
    record.update(headline)
    record["cpu_model"] = record["machine"]["cpu_model"]
    return record
