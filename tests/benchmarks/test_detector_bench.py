"""Detector latency benchmarks (pytest-benchmark), run on demand, not in the unit-test gate.

    .venv/bin/pytest -p no:cacheprovider -o addopts="" tests/benchmarks/test_detector_bench.py \
        --benchmark-only --benchmark-columns=min,median,mean,max,rounds

(``-o addopts=""`` overrides pyproject's ``--ignore=tests/benchmarks``.) Each case times one
``detect(frame)`` call on the recorded simulator sample, cycling frames, after warm-up rounds. The
ratio claims are checked from the medians of this same run by the last test:

* the segmentation-mask detector is >= 100x faster than YOLOv4-tiny (on the faster backend);
* YOLOv4 on depth is not slower than on RGB. Only the first convolution differs (1 vs 3 input
  channels, 0.3 % of YOLOv4's multiply-accumulates at 128x96), so the claim checked is "depth is cheaper
  analytically and not measurably slower", with a noise margin from the measured spread.

Weights are seeded and untrained (generated into the cache, ``ldvrl_runtime.paths.yolo_cache_dir()``, on first
use: ~10 s for YOLOv4).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ldvrl_bench.bench.detect import DetectConfig, build_row_detector

# One thread: on this shared 2-core machine a second thread did not lower latency for either network or backend
# (interleaved YOLOv4 128x96: ORT 80.7 vs 82.2 ms, OpenCV 105.5 vs 106.9 ms for 1 vs 2 threads). ORT's workers
# do not spin (DetectConfig default): spinning doubles latency when the cores are shared.
THREADS = 1
MEDIANS_MS: dict[str, float] = {}
SPREAD_MS: dict[str, float] = {}
MACS: dict[str, int] = {}

CASES = [
    ("seg", "segmentation", "ort"),
    ("yolov4-tiny", "rgb", "opencv"),
    ("yolov4-tiny", "rgb", "ort"),
    ("yolov4-tiny", "depth", "ort"),
    ("yolov4", "depth", "opencv"),
    ("yolov4", "rgb", "opencv"),
    ("yolov4", "depth", "ort"),
    ("yolov4", "rgb", "ort"),
]


@pytest.mark.parametrize("method, kind, backend", CASES, ids=["seg" if c[0] == "seg" else "/".join(c) for c in CASES])
def test_detect_latency(benchmark, shipped_sample, method, kind, backend):
    cfg = DetectConfig(method=method, input_kind="depth" if kind == "segmentation" else kind, backend=backend,
                       threads=THREADS)
    det = build_row_detector(cfg, shipped_sample)
    frames = shipped_sample.frames(det.input_kind.value)
    next_frame = itertools.cycle(frames).__next__
    heavy = method == "yolov4"
    benchmark.extra_info.update(det.describe())
    benchmark.pedantic(lambda: det.detect(next_frame()), rounds=40 if heavy else 300,
                       warmup_rounds=3 if heavy else 20, iterations=1)
    key = "/".join((method, kind, backend)) if method != "seg" else "seg"
    stats = benchmark.stats.stats
    MEDIANS_MS[key] = stats.median * 1e3
    SPREAD_MS[key] = stats.iqr * 1e3
    if method != "seg":
        MACS[key] = det.cfg.conv_macs(det.net_w, det.net_h)  # type: ignore[attr-defined]


@pytest.mark.filterwarnings("ignore::pytest_benchmark.logger.PytestBenchmarkWarning")
def test_ratio_claims_from_this_run(benchmark):
    """Uses the medians recorded above (requests ``benchmark`` only so that --benchmark-only runs it).

    Run with ``-s`` to see the ratios printed.
    """
    needed = ["seg", "yolov4-tiny/rgb/opencv", "yolov4-tiny/rgb/ort", "yolov4/depth/ort", "yolov4/rgb/ort",
              "yolov4/depth/opencv", "yolov4/rgb/opencv"]
    missing = [k for k in needed if k not in MEDIANS_MS]
    if missing:
        pytest.skip(f"run the whole file: no medians for {missing}")
    tiny_best = min(MEDIANS_MS["yolov4-tiny/rgb/opencv"], MEDIANS_MS["yolov4-tiny/rgb/ort"])
    speedup = tiny_best / MEDIANS_MS["seg"]
    print(f"seg is {speedup:.0f}x faster than the faster YOLOv4-tiny backend")  # shown with -s
    assert speedup >= 100, f"seg only {speedup:.0f}x faster than YOLOv4-tiny"
    for backend in ("ort", "opencv"):
        d, r = MEDIANS_MS[f"yolov4/depth/{backend}"], MEDIANS_MS[f"yolov4/rgb/{backend}"]
        assert MACS[f"yolov4/depth/{backend}"] < MACS[f"yolov4/rgb/{backend}"]
        margin = np.hypot(SPREAD_MS[f"yolov4/depth/{backend}"], SPREAD_MS[f"yolov4/rgb/{backend}"])
        print(f"{backend}: YOLOv4 rgb/depth median ratio {r / d:.3f} (analytic MAC ratio "
              f"{MACS[f'yolov4/rgb/{backend}'] / MACS[f'yolov4/depth/{backend}']:.4f})")
        assert d <= r + margin, f"{backend}: YOLOv4 depth {d:.2f} ms slower than RGB {r:.2f} ms (+- {margin:.2f})"
