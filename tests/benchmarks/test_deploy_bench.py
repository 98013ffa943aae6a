"""Deployment benchmarks (pytest-benchmark): encoders, policy inference on both backends, the tracker pipeline,
the env step; then the ratio claims checked from the medians of this same run. On demand, not in the gate:

    .venv/bin/pytest -p no:cacheprovider -o addopts="" tests/benchmarks/test_deploy_bench.py \\
        --benchmark-only --benchmark-columns=min,median,mean,max,rounds -s

(``-o addopts=""`` overrides pyproject's ``--ignore=tests/benchmarks``; ``-s`` prints the ratios.) To track
your own machine over time, save each run and compare against an earlier one:

    ... --benchmark-autosave                       # writes .benchmarks/<machine>/NNNN_<commit>.json
    ... --benchmark-compare=0001 --benchmark-compare-fail=median:25%   # fail if a median got 25% slower

Ratio claims (each from this run's medians, so machine load cancels to first order):

* the proposed pipeline (depth, seg-mask box, frame stack) is >= 10x faster per decision than the
  conventional one (RGB, YOLOv4 box, LSTM), both with the policy on ONNX Runtime;
* the frame-stack encoder is >= 1.5x faster than the LSTM encoder (torch, batch 1; the paper: ~2x);
  on ONNX Runtime the stack policy is faster than the LSTM policy;
* ONNX Runtime runs the proposed policy faster than torch eager (>= 1.2x).

Everything runs on one thread (torch, ORT intra-op, OpenCV); networks and YOLO weights are seeded and untrained
(latency does not depend on the weight values).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from ldvrl_bench.bench import pipeline as pb
from ldvrl_bench.bench.frames_sample import default_sample, load_sample
from ldvrl_runtime.frames import FrameSpec

THREADS = 1
MEDIANS_MS: dict[str, float] = {}
#: The claims: (faster, slower, at least this many times).
CLAIMS = [
    ("pipeline/proposed/ort", "pipeline/conventional/ort", 10.0),
    ("encoder/stack", "encoder/lstm", 1.5),
    ("policy/stack/ort", "policy/lstm/ort", 1.0),
    ("policy/stack/ort", "policy/stack/torch", 1.2),
]


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    import cv2

    old_t, old_cv = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(THREADS)
    cv2.setNumThreads(THREADS)
    yield
    torch.set_num_threads(old_t)
    cv2.setNumThreads(old_cv)


@pytest.fixture(scope="module")
def sample():
    path = default_sample()
    if not path.is_file():
        pytest.fail(f"{path} missing: ldvrl-bench dataset record --out {path}")
    return load_sample(path)


@pytest.fixture(scope="module")
def states(sample):
    """Normalised proposed-pipeline inputs: 5-frame depth stacks of the sample and their boxes."""
    from ldvrl_runtime.frames import normalize_bbox, normalize_depth

    d = sample.depth_m
    stacks = [normalize_depth(d[i - 4:i + 1]) for i in range(4, len(d))]
    boxes = [normalize_bbox(b) for b in sample.boxes[4:]]
    return stacks, boxes


def _record(benchmark, key: str) -> None:
    MEDIANS_MS[key] = benchmark.stats.stats.median * 1e3


@pytest.mark.parametrize("encoder", ["stack", "lstm"])
def test_encoder_latency(benchmark, states, encoder):
    net = pb.untrained_network(pb.PIPELINES["proposed"], FrameSpec())
    if encoder == "lstm":
        net = pb.untrained_network(pb.PIPELINES["proposed-lstm"], FrameSpec())
    frames = itertools.cycle([torch.from_numpy(s[None]) for s in states[0]]).__next__
    with torch.no_grad():
        benchmark.pedantic(lambda: net.encoder(frames()), rounds=300, warmup_rounds=20, iterations=1)
    _record(benchmark, f"encoder/{encoder}")


@pytest.mark.parametrize("encoder, backend", [("stack", "ort"), ("stack", "torch"), ("lstm", "ort"),
                                              ("lstm", "torch")])
def test_policy_latency(benchmark, states, tmp_path, encoder, backend):
    name = "proposed" if encoder == "stack" else "proposed-lstm"
    row = pb.PipelineRow(pb.PIPELINES[name], backend, "numpy")
    policy = pb.build_policy(row, pb.untrained_network(row.pipeline, FrameSpec()), THREADS, tmp_path)
    nxt = itertools.cycle(list(zip(*states, strict=True))).__next__
    benchmark.extra_info.update({"encoder": encoder, "backend": backend})
    benchmark.pedantic(lambda: policy.act(*nxt()), rounds=300, warmup_rounds=20, iterations=1)
    _record(benchmark, f"policy/{encoder}/{backend}")


@pytest.mark.parametrize("name", ["proposed", "proposed-lstm", "alternative", "conventional"])
def test_tracker_decision_latency(benchmark, sample, tmp_path, name):
    det_backend = "numpy" if pb.PIPELINES[name].detector == "seg" else "ort"
    decide = pb.build_row(pb.PipelineRow(pb.PIPELINES[name], "ort", det_backend), sample, THREADS, tmp_path)
    heavy = name == "conventional"
    benchmark.extra_info.update({"pipeline": name, "policy_backend": "ort", "detector_backend": det_backend})
    benchmark.pedantic(decide, rounds=30 if heavy else 300, warmup_rounds=3 if heavy else 20, iterations=1)
    _record(benchmark, f"pipeline/{name}/ort")


def test_env_step_latency(benchmark):
    from ldvrl_bench.sim import TrackingEnv

    env = TrackingEnv()
    rng = np.random.default_rng(0)
    env.reset(seed=0)

    def step() -> None:
        _, _, term, trunc, _ = env.step(int(rng.integers(8)))
        if term or trunc:
            env.reset(seed=int(rng.integers(1000)))

    try:
        benchmark.pedantic(step, rounds=60, warmup_rounds=3, iterations=1)
    finally:
        env.close()
    _record(benchmark, "env/step")


@pytest.mark.filterwarnings("ignore::pytest_benchmark.logger.PytestBenchmarkWarning")
def test_ratio_claims_from_this_run(benchmark):
    """Uses the medians recorded above (requests ``benchmark`` only so that --benchmark-only runs it)."""
    missing = [k for f, s, _ in CLAIMS for k in (f, s) if k not in MEDIANS_MS]
    if missing:
        pytest.skip(f"run the whole file: no medians for {sorted(set(missing))}")
    failures = []
    for fast, slow, at_least in CLAIMS:
        ratio = MEDIANS_MS[slow] / MEDIANS_MS[fast]
        print(f"{slow} / {fast} = {ratio:.2f} (claim >= {at_least})")
        if ratio < at_least:
            failures.append(f"{slow} / {fast} = {ratio:.2f} < {at_least}")
    assert not failures, "; ".join(failures)
