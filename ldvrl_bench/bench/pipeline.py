"""The end-to-end comparison of the paper's Fig. 1: the cost of one tracking decision, pipeline by pipeline.

One *decision* is what the runtime's tracker (:class:`ldvrl_runtime.pipeline.Tracker`, the one
``ldvrl-run`` flies) does each control period: the newest camera frame passes the fault checks and
joins the ring buffer of the last 5 (``ingest``), the detector finds the target's box in it
(``detect``), the 5 frames and the box are normalised (``preprocess``), the policy picks an action
(``infer``), and the action becomes a velocity command. Each decision is timed whole by
:func:`ldvrl_runtime.timing.time_callable` and by stage by the tracker's own ``StageTimer``
(``other`` is the rest: the command and bookkeeping).

The pipelines (:data:`PIPELINES`):

* ``proposed``: depth frames, the segmentation-mask box, the frame-stack encoder (the paper's choice);
* ``alternative``: depth frames, a YOLOv4-tiny box, the frame stack;
* ``conventional``: RGB frames, a YOLOv4 box, the LSTM encoder;
* ablations that change one choice of ``proposed``: ``proposed-lstm`` (LSTM encoder) and
  ``proposed-rgb`` (RGB frames).

Each runs with the policy on ONNX Runtime and on torch eager, and each YOLO detector on ONNX Runtime
and OpenCV DNN: one registry of rows (:func:`pipeline_rows`) drives the whole matrix, and a row that
fails is recorded with its error while the others still run.

The networks are seeded and **untrained** (same architecture as the shipped DQN, only the studied
choice changed): latency does not depend on the weight values, and the output says so. Frames are the
recorded simulator sample (``datasets/sim_sample.npz``: depth, RGB and segmentation of consecutive
steps), fed one per decision, cycling. Rows are timed in alternating rounds so that on a machine whose
load drifts they share its state; ratios between rows of one run are what to compare.
"""

from __future__ import annotations

import csv
import itertools
import os
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ldvrl_bench.agents.dqn import DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig, QNetwork
from ldvrl_bench.agents.torch_policy import TorchPolicy
from ldvrl_bench.bench.floor import count_flops, decision_floor, machine_rates, weight_bytes
from ldvrl_bench.bench.frames_sample import load_sample
from ldvrl_bench.models.export import export_onnx_bytes, onnx_metadata
from ldvrl_bench.yolo.files import ensure_model
from ldvrl_runtime.actions import ActionSpeeds
from ldvrl_runtime.detectors.registry import ULTRALYTICS_ARCHS, YOLO_BACKENDS, DetectorOptions, get_detector
from ldvrl_runtime.detectors.registry import build_detector as build_registered
from ldvrl_runtime.fileio import atomic_open, write_bytes_atomic, write_json_atomic, write_text_atomic
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io.base import Frame
from ldvrl_runtime.pipeline import Tracker
from ldvrl_runtime.policy import OnnxPolicy
from ldvrl_runtime.timing import StageTimer, TimingResult, time_callable

#: The stages of one decision, in order: the tracker's (``ingest``: fault checks and ring buffer) and
#: ``other`` = total minus those (command, the tracker's bookkeeping, the benchmark's frame feed).
STAGES = ("ingest", "detect", "preprocess", "infer", "other")
POLICY_BACKENDS = ("ort", "torch")
#: YOLO network input (width, height): the smallest multiple of 32 that holds a 128 x 72 frame.
YOLO_SIZE = (128, 96)


@dataclass(frozen=True)
class Pipeline:
    """One pipeline of the Fig. 1 comparison.

    Attributes:
        name: its name in tables and JSON.
        frames: "depth" or "rgb": what the policy reads (and the YOLO detector, if any).
        detector: "seg", "yolov4-tiny" or "yolov4".
        encoder: "stack" or "lstm".
        description: one line for the table.
    """

    name: str
    frames: str
    detector: str
    encoder: str
    description: str


PIPELINES: dict[str, Pipeline] = {p.name: p for p in (
    Pipeline("proposed", "depth", "seg", "stack", "depth, seg-mask box, frame stack (the paper's)"),
    Pipeline("alternative", "depth", "yolov4-tiny", "stack", "depth, YOLOv4-tiny box, frame stack"),
    Pipeline("conventional", "rgb", "yolov4", "lstm", "RGB, YOLOv4 box, LSTM"),
    Pipeline("proposed-lstm", "depth", "seg", "lstm", "proposed with the LSTM encoder"),
    Pipeline("proposed-rgb", "rgb", "seg", "stack", "proposed with RGB frames"),
    Pipeline("alternative-yolo11n", "depth", "yolo11n", "stack",
             "depth, YOLO11n box (trained Ultralytics ONNX on RGB), frame stack"),
)}


@dataclass(frozen=True)
class PipelineRow:
    """One row of the matrix: a pipeline, the policy's backend and the detector's backend."""

    pipeline: Pipeline
    backend: str
    detector_backend: str

    @property
    def label(self) -> str:
        det = "" if self.detector_backend == "numpy" else f" det={self.detector_backend}"
        return f"{self.pipeline.name} [{self.backend}{det}]"


def pipeline_rows(names: Sequence[str] | None = None, backends: Sequence[str] = POLICY_BACKENDS,
                  detector_backends: Sequence[str] | None = None) -> list[PipelineRow]:
    """The rows to run: every named pipeline x policy backend x detector backend.

    Args:
        names: pipelines (default: all of :data:`PIPELINES`, in order).
        backends: policy backends ("ort", "torch").
        detector_backends: YOLO backends to include ("ort", "opencv"; default both).

    Raises:
        ValueError: an unknown pipeline or backend (the message lists the valid ones).
    """
    names = list(PIPELINES) if names is None else list(names)
    for n in names:
        if n not in PIPELINES:
            raise ValueError(f"unknown pipeline {n!r}; valid: {', '.join(PIPELINES)}")
    for b in backends:
        if b not in POLICY_BACKENDS:
            raise ValueError(f"unknown policy backend {b!r}; valid: {', '.join(POLICY_BACKENDS)}")
    yolo_backends = YOLO_BACKENDS if detector_backends is None else tuple(detector_backends)
    for b in yolo_backends:
        if b not in YOLO_BACKENDS:
            raise ValueError(f"unknown detector backend {b!r}; valid: {', '.join(YOLO_BACKENDS)}")
    rows = []
    for n in names:
        p = PIPELINES[n]
        registered = get_detector(p.detector).backends  # the seg mask: ("numpy",); YOLO: ("ort", "opencv")
        dets = [d for d in registered if len(registered) == 1 or d in yolo_backends]
        rows += [PipelineRow(p, b, d) for d in dets for b in backends]
    return rows


@dataclass(frozen=True)
class PipelineTiming:
    """How long each row is timed.

    Attributes:
        warmup: untimed decisions first (>= 1).
        min_runs: timed decisions at least, over all rounds.
        min_time_s: timed seconds at least, over all rounds.
        max_runs: timed decisions at most, over all rounds.
        rounds: alternating rounds (rows take turns; samples are pooled).
    """

    warmup: int = 20
    min_runs: int = 200
    min_time_s: float = 2.0
    max_runs: int | None = 20_000
    rounds: int = 4


# ------------------------------------------------------------------------------------------- building


def network_config(encoder: str) -> NetworkConfig:
    """The shipped DQN's architecture (tuned preset) with ``encoder`` swapped in."""
    return replace(DQNConfig.tuned().network, encoder=encoder)


def untrained_network(pipeline: Pipeline, spec: FrameSpec, seed: int = 0) -> QNetwork:
    """The seeded, untrained Q-network of a pipeline (fp32, eval mode)."""
    torch.manual_seed(seed)
    return QNetwork(spec, network_config(pipeline.encoder)).eval()


def build_policy(row: PipelineRow, net: QNetwork, threads: int, workdir: Path) -> Any:
    """The row's policy behind the runtime's Policy interface: OnnxPolicy (exported) or TorchPolicy."""
    if row.backend == "torch":
        return TorchPolicy(net, net.n_actions)

    meta = onnx_metadata(net.spec, row.pipeline.encoder, net.n_actions, ActionSpeeds(), "dqn",
                         "untrained (pipeline benchmark)", "none")
    path = workdir / f"{row.pipeline.name}-{row.pipeline.frames}-{row.pipeline.encoder}.onnx"
    if not path.is_file():
        write_bytes_atomic(path, export_onnx_bytes(net, meta))
    return OnnxPolicy(path, intra_op_threads=threads)


def build_detector(row: PipelineRow, target_id: int, threads: int, seed: int = 0) -> Any:
    """The row's detector from the runtime's registry (YOLO on the row's backend, seeded weights generated
    into the cache by the toolkit when missing)."""
    p = row.pipeline
    get_detector(p.detector)  # an unknown name fails here, naming the registered ones
    if p.detector == "seg":
        return build_registered("seg", DetectorOptions(target_id=target_id))
    if p.detector in ULTRALYTICS_ARCHS:  # the shipped trained model (no seeded variant), RGB frames
        return build_registered(p.detector, DetectorOptions(input_kind="rgb", size=YOLO_SIZE, threads=threads))

    ensure_model(p.detector, 1, p.frames, seed=seed, onnx=row.detector_backend == "ort")
    return build_registered(p.detector, DetectorOptions(input_kind=p.frames, backend=row.detector_backend,
                                                         size=YOLO_SIZE, threads=threads, seed=seed))


# ------------------------------------------------------------------------------------------- deciding


class TimedTracker:
    """Feeds the runtime's :class:`~ldvrl_runtime.pipeline.Tracker` one frame per call, each with a decision due:
    one call is one whole decision as ``ldvrl-run`` makes it (fault checks, ring buffer, detector,
    THE preprocessing, policy, command), and the tracker's own stage timer gives the breakdown."""

    def __init__(self, detector: Any, policy: Any, spec: FrameSpec, speeds: ActionSpeeds,
                 frames: Sequence[tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]]) -> None:
        self.tracker = Tracker(detector, policy, spec, speeds)
        self.period = self.tracker.frame_period_s
        self._next = itertools.cycle(frames).__next__
        self._t = 0.0

    @property
    def timer(self) -> StageTimer:
        return self.tracker.timer

    def __call__(self) -> Any:
        depth, rgb, seg = self._next()
        self._t += self.period
        return self.tracker.step(Frame(self._t, depth_m=depth, rgb=rgb, seg=seg, decide=True))


@contextmanager
def _threads(n: int) -> Iterator[None]:
    import cv2

    old_t, old_cv = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(n)
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old_t)
        cv2.setNumThreads(old_cv)


@dataclass
class _Prepared:
    row: PipelineRow
    decide: TimedTracker
    totals: list[float] = field(default_factory=list)


def _frames_for(sample: Any, pipeline: Pipeline, detector_kind: str,
                ) -> list[tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]]:
    """(depth, rgb, seg) per recorded step, with only what this pipeline's policy and detector read."""
    need = {pipeline.frames, detector_kind}
    depth = sample.frames("depth") if "depth" in need else None
    rgb = sample.frames("rgb") if "rgb" in need else None
    seg = sample.frames("segmentation") if "segmentation" in need else None
    return [(None if depth is None else depth[i], None if rgb is None else rgb[i], None if seg is None else seg[i])
            for i in range(len(sample))]


def _row_result(prep: _Prepared | None, row: PipelineRow, error: str | None) -> dict[str, Any]:
    p = row.pipeline
    base: dict[str, Any] = {"name": p.name, "backend": row.backend, "detector": p.detector,
                            "detector_backend": row.detector_backend, "frames": p.frames, "encoder": p.encoder,
                            "label": row.label, "trained": False}
    if prep is None or error is not None:
        return {**base, "error": error, "p50_ms": None, "p90_ms": None, "p99_ms": None, "stages": {}}
    total = TimingResult(samples_ms=prep.totals)
    stages: dict[str, dict[str, float]] = {}
    sums = np.zeros(len(prep.totals))
    for s in STAGES[:-1]:
        smp = np.asarray(prep.decide.timer.samples_ms[s][-len(prep.totals):])
        sums += smp
        r = TimingResult(samples_ms=list(smp))
        stages[s] = {"p50_ms": r.p50_ms, "p99_ms": r.p99_ms, "mean_ms": r.mean_ms}
    other = TimingResult(samples_ms=list(np.maximum(np.asarray(prep.totals) - sums, 0.0)))
    stages["other"] = {"p50_ms": other.p50_ms, "p99_ms": other.p99_ms, "mean_ms": other.mean_ms}
    summ = total.summary()
    return {**base, "error": None, "n": total.n, "p50_ms": total.p50_ms, "p90_ms": total.p90_ms,
            "p99_ms": total.p99_ms, "mean_ms": total.mean_ms, "std_ms": summ["std_ms"], "stages": stages,
            "samples_ms": summ["samples_ms"]}


def build_row(row: PipelineRow, sample: Any, threads: int, workdir: Path, seed: int = 0) -> TimedTracker:
    """A ready decision-maker for one row: untrained network, its policy backend, its detector, the frames.

    Args:
        row: the row.
        sample: the recorded frames (a ``FrameSample`` with one target id).
        threads: threads for ORT / OpenCV (torch's are the caller's).
        workdir: where the ORT rows' exported models are written.
        seed: network and YOLO weights seed.
    """
    ids = np.unique(sample.target_ids)
    if ids.size != 1:
        raise ValueError(f"the frame sample has target ids {ids.tolist()}; the seg detector needs exactly one")
    p = row.pipeline
    spec = FrameSpec(input_kind=p.frames)
    net = untrained_network(p, spec, seed)
    detector = build_detector(row, int(ids[0]), threads, seed)
    return TimedTracker(detector, build_policy(row, net, threads, workdir), spec, ActionSpeeds(),
                        _frames_for(sample, p, detector.input_kind.value))


def run_pipeline_bench(rows: Sequence[PipelineRow] | None = None, *, threads: int = 1,
                       timing: PipelineTiming | None = None, sample: Any = None, seed: int = 0,
                       floor: bool = True, quick_floor: bool = False,
                       progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Time every row; a row that fails to build or run is recorded with its error, the rest still run.

    Args:
        rows: the matrix (default :func:`pipeline_rows`).
        threads: threads for torch, ORT (intra-op) and OpenCV.
        timing: warm-up and stopping rule.
        sample: the recorded frames (default: the shipped sample).
        seed: seed of the untrained networks and the YOLO weights.
        floor: also measure this CPU's GEMM rate and bandwidth, and each row's floor.
        quick_floor: small floor measurements (tests).
        progress: called with a line per step.

    Returns:
        ``{"pipelines": [row, ...], "floor": {...}, "ratios": {...}, "trained": False, "note": ...}``.
    """
    rows = pipeline_rows() if rows is None else list(rows)
    timing = timing or PipelineTiming()
    if timing.rounds < 1 or timing.warmup < 1 or timing.min_runs < 1:
        raise ValueError(f"timing needs rounds, warmup and min_runs >= 1, got {timing}")
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
    say = progress or (lambda _: None)
    sample = sample if sample is not None else load_sample()
    prepared: list[_Prepared | None] = []
    errors: list[str | None] = []
    with _threads(threads), tempfile.TemporaryDirectory(prefix="ldvrl-pipeline-") as tmp:
        for row in rows:
            say(f"building {row.label}")
            try:
                decide = build_row(row, sample, threads, Path(tmp), seed)
                for _ in range(timing.warmup):
                    decide()
                prepared.append(_Prepared(row, decide))
                errors.append(None)
            except Exception as e:  # one failing row is recorded; the others still run
                prepared.append(None)
                errors.append(f"{type(e).__name__}: {e}")
                say(f"  failed: {errors[-1]}")
        chunk_runs = max(1, -(-timing.min_runs // timing.rounds))
        chunk_max = None if timing.max_runs is None else max(1, timing.max_runs // timing.rounds)
        for r in range(timing.rounds):
            say(f"round {r + 1}/{timing.rounds}")
            for k, prep in enumerate(prepared):
                if prep is None:
                    continue
                try:
                    res = time_callable(prep.decide, warmup=1, min_runs=chunk_runs,
                                        min_time_s=timing.min_time_s / timing.rounds, max_runs=chunk_max)
                    prep.totals.extend(res.samples_ms)
                    # the chunk's warm-up decision was staged too: drop it, so stages align with the totals
                    for smp in prep.decide.timer.samples_ms.values():
                        del smp[len(smp) - res.n - 1]
                except Exception as e:
                    errors[k] = f"{type(e).__name__}: {e}"
                    prepared[k] = None
        results = [_row_result(prep, row, err) for prep, row, err in zip(prepared, rows, errors, strict=True)]
    out: dict[str, Any] = {"pipelines": results, "threads": threads, "timing": asdict(timing), "trained": False,
                           "note": "Q-networks are seeded and untrained, and so are the YOLOv4 weights (the "
                                   "yolo11n row runs the shipped trained file): latency only, no tracking",
                           "frames": {"sample": str(getattr(sample, "meta", {}).get("path", "sim_sample")),
                                      "n": len(sample)}}
    if floor:
        out["floor"] = floor_report(rows, results, threads=threads, quick=quick_floor)
    out["ratios"] = ratios(results)
    return out


def floor_report(rows: Sequence[PipelineRow], results: list[dict[str, Any]], *, threads: int = 1,
                 quick: bool = False) -> dict[str, Any]:
    """This CPU's rates, and per policy (frames x encoder) its FLOPs, weight bytes and floor; each row gets
    ``floor_ms`` and ``p50_over_floor``/``p99_over_floor`` (its total latency as a multiple of the floor)."""
    nets: dict[tuple[str, str], dict[str, Any]] = {}
    for row in rows:
        key = (row.pipeline.frames, row.pipeline.encoder)
        if key in nets:
            continue
        spec = FrameSpec(input_kind=key[0])
        net = untrained_network(row.pipeline, spec)
        x = torch.zeros(1, spec.channels, spec.height, spec.width)
        nets[key] = {"frames": key[0], "encoder": key[1], "flops": count_flops(net, x, torch.zeros(1, 4))["total"],
                     "weight_bytes": weight_bytes(net)}
    biggest = max((n["weight_bytes"] for n in nets.values()), default=1)
    rates = machine_rates(biggest, threads=threads, quick=quick)
    for n in nets.values():
        n.update(decision_floor(n["flops"], n["weight_bytes"], rates))
    for res in results:
        n = nets[(res["frames"], res["encoder"])]
        res["floor_ms"] = n["floor_ms"]
        if res.get("p50_ms") is not None:
            res["p50_over_floor"] = res["p50_ms"] / n["floor_ms"]
            res["p99_over_floor"] = res["p99_ms"] / n["floor_ms"]
    return {"rates": rates, "policies": list(nets.values()),
            "method": "floor = max(FLOPs / single-core fp32 GEMM rate, weight bytes / read bandwidth of a "
                      "weights-sized buffer); DRAM bandwidth is reported beside it"}


def _p(results: list[dict[str, Any]], name: str, backend: str, det: str | None = None,
       key: str = "p50_ms") -> float | None:
    for r in results:
        if r["name"] == name and r["backend"] == backend and (det is None or r["detector_backend"] == det) \
                and r.get(key) is not None:
            return float(r[key])
    return None


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b <= 0 else a / b


def ratios(results: list[dict[str, Any]]) -> dict[str, float | None]:
    """The headline ratios of one run (p50 over p50; None when a row is missing or failed)."""
    out: dict[str, float | None] = {}
    for be in POLICY_BACKENDS:
        prop = _p(results, "proposed", be)
        out[f"conventional/proposed ({be}, det ort)"] = _ratio(_p(results, "conventional", be, "ort"), prop)
        out[f"conventional/proposed ({be}, det opencv)"] = _ratio(_p(results, "conventional", be, "opencv"), prop)
        out[f"alternative/proposed ({be}, det ort)"] = _ratio(_p(results, "alternative", be, "ort"), prop)
        out[f"proposed-lstm/proposed ({be})"] = _ratio(_p(results, "proposed-lstm", be), prop)
        out[f"proposed-rgb/proposed ({be})"] = _ratio(_p(results, "proposed-rgb", be), prop)
        out[f"proposed-lstm/proposed infer ({be})"] = _ratio(_stage(results, "proposed-lstm", be),
                                                             _stage(results, "proposed", be))
    out["torch/ort (proposed)"] = _ratio(_p(results, "proposed", "torch"), _p(results, "proposed", "ort"))
    return out


def _stage(results: list[dict[str, Any]], name: str, backend: str, stage: str = "infer") -> float | None:
    for r in results:
        if r["name"] == name and r["backend"] == backend and r.get("stages"):
            return float(r["stages"][stage]["p50_ms"])
    return None


# --------------------------------------------------------------------------------------------- output

TABLE_COLUMNS = ("name", "backend", "detector", "detector_backend", "frames", "encoder", "n", "p50_ms", "p90_ms",
                 "p99_ms", "ingest_p50_ms", "detect_p50_ms", "preprocess_p50_ms", "infer_p50_ms", "other_p50_ms",
                 "floor_ms", "p99_over_floor", "error")


def _flat(row: dict[str, Any]) -> dict[str, Any]:
    d = dict(row)
    for s in STAGES:
        d[f"{s}_p50_ms"] = row["stages"].get(s, {}).get("p50_ms") if row.get("stages") else None
    return d


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3f}" if v < 100 else f"{v:.1f}"
    return "" if v is None else str(v)


def markdown_table(results: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table (times in ms)."""
    head = "| " + " | ".join(TABLE_COLUMNS) + " |\n|" + "---|" * len(TABLE_COLUMNS) + "\n"
    return head + "".join("| " + " | ".join(_fmt(_flat(r).get(c)) for c in TABLE_COLUMNS) + " |\n" for r in results)


def write_outputs(out_dir: str | os.PathLike[str], record: dict[str, Any]) -> list[Path]:
    """``pipeline.json`` (the record), ``pipeline.csv``, ``pipeline.md`` and ``pipeline.png``, atomically."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = record["results"]
    paths = [write_json_atomic(out / "pipeline.json", record)]
    with atomic_open(out / "pipeline.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(TABLE_COLUMNS)
        for r in res["pipelines"]:
            f = _flat(r)
            w.writerow([f.get(c) for c in TABLE_COLUMNS])
    paths.append(out / "pipeline.csv")
    m = record["machine"]
    lines = ["# One tracking decision, pipeline by pipeline (paper Fig. 1)", "",
             f"Machine: {m['cpu_model']}, {m['usable_cpus']} usable CPUs; threads: {res['threads']}; "
             f"onnxruntime {record['versions'].get('onnxruntime')}, torch {record['versions'].get('torch')}.",
             f"Networks and YOLO weights: seeded, **untrained** (latency only). Timing: {res['timing']}.", ""]
    if record.get("config", {}).get("command"):
        lines += [f"Command: `{record['config']['command']}`", ""]
    lines += [markdown_table(res["pipelines"]), "", "## Ratios (p50, same run)", ""]
    lines += [f"- {k}: {_fmt(v)}" for k, v in res["ratios"].items()]
    if "floor" in res:
        fl = res["floor"]
        lines += ["", "## Floor", "", fl["method"], "",
                  f"Rates: {', '.join(f'{k} {v:.4g}' for k, v in fl['rates'].items())}", ""]
        lines += [f"- {p['frames']}/{p['encoder']}: {p['flops'] / 1e6:.1f} MFLOP, {p['weight_bytes'] / 1e6:.2f} MB "
                  f"-> compute {p['compute_ms']:.3f} ms, memory {p['memory_ms']:.3f} ms (DRAM "
                  f"{p['memory_dram_ms']:.3f} ms): floor {p['floor_ms']:.3f} ms ({p['bound']}-bound)"
                  for p in fl["policies"]]
    paths.append(write_text_atomic(out / "pipeline.md", "\n".join(lines) + "\n"))
    paths.append(write_chart(out / "pipeline.png", res["pipelines"]))
    return paths


def write_chart(path: Path, results: list[dict[str, Any]]) -> Path:
    """Stacked horizontal bars of the p50 stages per row; the right panel zooms on the sub-5-ms rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    ok = [r for r in results if r.get("stages")]
    colors = {"ingest": "#117733", "detect": "#cc6677", "preprocess": "#ddcc77", "infer": "#4477aa",
              "other": "#999999"}
    fast = [r for r in ok if r["p50_ms"] < 5.0]
    panels = [(ok, "all rows")] + ([(fast, "rows under 5 ms")] if fast and len(fast) < len(ok) else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 0.45 * max(4, len(ok)) + 1.5), squeeze=False)
    for ax, (rs, title) in zip(axes[0], panels, strict=True):
        labels = [r["label"] for r in rs]
        left = np.zeros(len(rs))
        for s in STAGES:
            w = np.array([r["stages"][s]["p50_ms"] for r in rs])
            ax.barh(range(len(rs)), w, left=left, color=colors[s], label=s)
            left += w
        for i, r in enumerate(rs):
            ax.text(left[i], i, f" {r['p50_ms']:.3g}", va="center", fontsize=7)
        ax.set_yticks(range(len(rs)))
        ax.set_yticklabels(labels, fontsize=7)
        ax.invert_yaxis()
        ax.set_xlabel("ms per decision (p50 of each stage; text: p50 total)")
        ax.set_title(f"One decision (untrained networks): {title}", fontsize=9)
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=120)
    plt.close(fig)
    return path
