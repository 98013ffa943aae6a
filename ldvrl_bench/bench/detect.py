"""Detection latency benchmarks: ``ldvrl-bench detect`` and the paper's Figs. 13 and 14.

Method (the field's practice, MLPerf SingleStream style):

* frames are the recorded simulator sample (``datasets/sim_sample.npz``), fed one at a time in
  order, cycling; each timed call is a whole ``Detector.detect(frame)``: pre-processing (letterbox,
  normalisation), the network, decoding, NMS and mapping the box back, i.e. "the processing time
  required to detect an object and return the bounding box from a single image" (paper section 5);
* warm-up calls are made and discarded (the first ``forward()`` is never timed), then calls are
  timed one by one with ``ldvrl_runtime.timing.time_callable`` until both a minimum count and a
  minimum time are reached;
* the thread count is fixed and reported for every row; p50/p90/p99/mean are reported (p90 is
  MLPerf's SingleStream metric) and every sample is kept in the JSON and the samples CSV;
* every result goes through ``result_record``: machine, versions, seed, config, backend options,
  plus the load average before and after (the machine may be shared).

Model weights are seeded and untrained (``"trained": false``): latency does not depend on the
weight values, but the boxes they produce mean nothing.
"""

from __future__ import annotations

import csv
import itertools
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ldvrl_bench.bench.frames_sample import DEFAULT_SAMPLE, FrameSample, load_sample
from ldvrl_bench.yolo.files import GENERATED_DIR, ModelFiles, ensure_model, export_onnx_file
from ldvrl_runtime.detectors.base import Detector
from ldvrl_runtime.detectors.darknet_cfg import check_net_size
from ldvrl_runtime.detectors.model_files import read_sidecar, sha256_file
from ldvrl_runtime.detectors.segmask import SegMaskDetector
from ldvrl_runtime.provenance import result_record, write_json_atomic
from ldvrl_runtime.timing import TimingResult, time_callable

METHODS = ("seg", "yolov4-tiny", "yolov4")
BACKENDS = ("opencv", "ort")
INPUTS = ("depth", "rgb")
#: Alternating rounds of the Fig. 14 depth/RGB pair.
FIG14_ROUNDS = 10
#: Frames on which ``run_detect`` counts detections (after timing, untimed).
DETECTION_CHECK_FRAMES = 16
SWEEP_SIZES: tuple[tuple[int, int], ...] = ((128, 96), (256, 160), (416, 416))


def usable_cpus() -> int:
    """CPUs this process may run on (the default thread count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _loadavg() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        return None


@dataclass(frozen=True)
class Timing:
    """How long to time each configuration.

    Attributes:
        warmup: untimed calls first (>= 1).
        min_runs: timed calls at least.
        min_time_s: timed seconds at least.
        max_runs: timed calls at most.
    """

    warmup: int = 10
    min_runs: int = 30
    min_time_s: float = 2.0
    max_runs: int | None = 5000


@dataclass(frozen=True)
class DetectConfig:
    """One detection benchmark configuration (what ``ldvrl-bench detect`` runs).

    Attributes:
        method: ``"seg"``, ``"yolov4-tiny"`` or ``"yolov4"``.
        input: ``"depth"`` or ``"rgb"`` (YOLO only; seg always reads the segmentation mask).
        size: network input (width, height), multiple of 32 (YOLO only).
        backend: ``"opencv"`` or ``"ort"`` (YOLO only).
        threads: thread count (OpenCV ``setNumThreads`` / ORT ``intra_op_num_threads``).
        classes: 1 or 80: which shipped cfg (YOLO only, when ``cfg`` is not given).
        seed: seed of the generated weights.
        cfg: a cfg instead of the shipped one.
        weights: darknet weights for ``cfg`` (else seeded weights are generated).
        onnx: an ONNX model instead of exporting one (``backend="ort"``).
        graph_optimization_level: ORT graph optimisation level.
        allow_spinning: ORT worker-thread spinning.
        winograd: OpenCV Winograd convolutions.
        conf_threshold: detection threshold.
        sample: the recorded frame sample.
        frames: use only the first ``frames`` frames of the sample (None = all).
    """

    method: str = "seg"
    input: str = "depth"
    size: tuple[int, int] = (128, 96)
    backend: str = "ort"
    threads: int = field(default_factory=usable_cpus)
    classes: int = 1
    seed: int = 0
    cfg: str | None = None
    weights: str | None = None
    onnx: str | None = None
    graph_optimization_level: str = "all"
    allow_spinning: bool = False
    winograd: bool = True
    conf_threshold: float = 0.25
    sample: str = str(DEFAULT_SAMPLE)
    frames: int | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.input not in INPUTS:
            raise ValueError(f"input must be one of {INPUTS}, got {self.input!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 1:
            raise ValueError(f"threads must be an integer >= 1, got {self.threads!r}")
        if self.classes not in (1, 80) and self.cfg is None:
            raise ValueError(f"classes must be 1 or 80 (the shipped cfgs), got {self.classes!r}")
        if self.weights is not None and self.cfg is None:
            raise ValueError("--weights needs --cfg (the cfg the weights belong to)")
        check_net_size(*self.size)

    @property
    def label(self) -> str:
        """Short row label, e.g. ``yolov4-tiny/rgb/ort/128x96/t2``."""
        if self.method == "seg":
            return "seg"
        label = f"{self.method}/{self.input}/{self.backend}/{self.size[0]}x{self.size[1]}/t{self.threads}"
        if self.backend == "ort" and self.graph_optimization_level != "all":
            label += f"/opt-{self.graph_optimization_level}"
        if self.backend == "ort" and self.allow_spinning:
            label += "/spin"
        if self.backend == "opencv" and not self.winograd:
            label += "/no-winograd"
        return label

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["size"] = f"{self.size[0]}x{self.size[1]}"
        return d


def model_files_for(cfg: DetectConfig, generated_dir: str | os.PathLike[str] | None = None) -> ModelFiles:
    """The cfg/weights/ONNX a YOLO config runs on, generating what is missing.

    Args:
        cfg: the benchmark configuration (a YOLO method).
        generated_dir: where generated files go (default ``weights/generated``).

    Returns:
        The ModelFiles (``onnx`` is only guaranteed to exist for ``backend="ort"``).
    """
    gen = Path(generated_dir) if generated_dir is not None else GENERATED_DIR
    want_onnx = cfg.backend == "ort" and cfg.onnx is None
    if cfg.weights is None:
        files = ensure_model(cfg.method, cfg.classes, cfg.input, seed=cfg.seed, cfg_path=cfg.cfg, out_dir=gen,
                             onnx=want_onnx)
    else:
        weights, cfg_path = Path(cfg.weights), Path(cfg.cfg)  # type: ignore[arg-type]
        onnx_path = gen / f"{weights.stem}.onnx"
        if want_onnx:
            # Keyed by the weights' sha256: re-export when the weights changed since the last export.
            wsha = sha256_file(weights) if weights.is_file() else None
            onnx_path = gen / f"{weights.stem}.{(wsha or 'missing')[:12]}.onnx"
            side = read_sidecar(onnx_path) if onnx_path.is_file() else None
            if side is None or side.get("weights_sha256") != wsha:
                export_onnx_file(cfg_path, weights, onnx_path, dynamic_size=True)  # raises on missing weights
        files = ModelFiles(cfg_path, weights, onnx_path)
    if cfg.onnx is not None:
        files = replace(files, onnx=Path(cfg.onnx))
    return files


def build_detector(cfg: DetectConfig, sample: FrameSample | None = None,
                   generated_dir: str | os.PathLike[str] | None = None) -> Detector:
    """The detector a configuration describes.

    Args:
        cfg: the configuration.
        sample: the frames (seg needs the target id from it).
        generated_dir: where generated model files go.

    Returns:
        A ready detector.
    """
    if cfg.method == "seg":
        if sample is None:
            raise ValueError("the seg detector needs the sample (for the target id)")
        ids = np.unique(sample.target_ids)
        if ids.size != 1:
            raise ValueError(f"the sample has several target ids {ids.tolist()}; the seg benchmark needs one")
        return SegMaskDetector(target_id=int(ids[0]))
    files = model_files_for(cfg, generated_dir)
    if cfg.backend == "opencv":
        from ldvrl_runtime.detectors.darknet_yolo import DarknetYoloDetector

        return DarknetYoloDetector(files.cfg, files.weights, size=cfg.size, threads=cfg.threads,
                                   winograd=cfg.winograd, conf_threshold=cfg.conf_threshold)
    from ldvrl_runtime.detectors.onnx_yolo import OnnxYoloDetector

    return OnnxYoloDetector(files.onnx, size=cfg.size, intra_op_threads=cfg.threads,
                            graph_optimization_level=cfg.graph_optimization_level,
                            allow_spinning=cfg.allow_spinning, conf_threshold=cfg.conf_threshold)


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
    next_frame: Callable[[], np.ndarray] = itertools.cycle(frames).__next__
    detect = detector.detect
    return time_callable(lambda: detect(next_frame()), warmup=timing.warmup, min_runs=timing.min_runs,
                         min_time_s=timing.min_time_s, max_runs=timing.max_runs)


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
        detector = build_detector(cfg, sample, generated_dir)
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
                det = detector.detect
                res = time_callable(lambda d=det, f=next_frame: d(f()), warmup=chunk.warmup,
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
        rows.append({"label": cfg.label, "method": cfg.method, "input": kind if cfg.method == "seg" else cfg.input,
                     "size": None if cfg.method == "seg" else f"{cfg.size[0]}x{cfg.size[1]}",
                     "backend": "numpy" if cfg.method == "seg" else cfg.backend,
                     "threads": None if cfg.method == "seg" else cfg.threads,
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


# ---------------------------------------------------------------------- the paper's comparisons
SUMMARY_COLUMNS = ("figure", "label", "method", "input", "backend", "threads", "size", "gmacs", "n", "p50_ms",
                   "p90_ms", "p99_ms", "mean_ms", "std_ms", "min_ms", "max_ms", "throughput_per_s", "timed_frames",
                   "detected_frames", "frames")


def compare_configs(*, threads: int, fig13_input: str = "rgb", classes: int = 1, seed: int = 0,
                    sizes: Sequence[tuple[int, int]] = SWEEP_SIZES, sample: str = str(DEFAULT_SAMPLE),
                    cfg_overrides: dict[str, str] | None = None) -> list[tuple[str, DetectConfig]]:
    """The (figure, config) list of ``detect --compare``.

    Args:
        threads: thread count of every YOLO row.
        fig13_input: input kind of the YOLO rows of Fig. 13.
        classes: 1 or 80 (which shipped cfgs).
        seed: weights seed.
        sizes: the input-size sweep.
        sample: the frame sample.
        cfg_overrides: ``{method: cfg path}`` to run other cfgs in a method's place (tests use tiny ones).
            An override cfg is used for both inputs, so it must match the input kind it is run on.

    Returns:
        Figure name and configuration of each row, in order.
    """
    over = cfg_overrides or {}
    base = {"threads": threads, "classes": classes, "seed": seed, "sample": sample}

    def yolo(method: str, inp: str, backend: str, size: tuple[int, int] = (128, 96), t: int = threads,
             **opts: Any) -> DetectConfig:
        cfg = over.get(f"{method}:{inp}", over.get(method))
        return DetectConfig(method=method, input=inp, backend=backend, size=size, cfg=cfg, **{**base, "threads": t},
                            **opts)

    rows: list[tuple[str, DetectConfig]] = [("fig13", DetectConfig(method="seg", **base))]
    rows += [("fig13", yolo(m, fig13_input, b)) for m in ("yolov4-tiny", "yolov4") for b in BACKENDS]
    rows += [("fig14", yolo("yolov4", inp, b)) for b in BACKENDS for inp in INPUTS]
    rows += [("size_sweep", yolo(m, fig13_input, b, s)) for m in ("yolov4-tiny", "yolov4") for s in sizes
             for b in BACKENDS]
    tcounts = sorted({1, threads})
    rows += [("tiny_backends", yolo("yolov4-tiny", fig13_input, b, t=t)) for b in BACKENDS for t in tcounts]
    # Why one backend is faster: ORT without its layout (NCHWc) optimisations, OpenCV without Winograd,
    # and ORT with spinning worker threads (which fight other processes on a shared machine).
    rows += [("tiny_backends", yolo("yolov4-tiny", fig13_input, "ort", graph_optimization_level="extended")),
             ("tiny_backends", yolo("yolov4-tiny", fig13_input, "opencv", winograd=False))]
    if threads > 1:
        rows.append(("tiny_backends", yolo("yolov4-tiny", fig13_input, "ort", allow_spinning=True)))
    return rows


def _p50(rows: list[dict[str, Any]], figure: str, **match: Any) -> float | None:
    for r in rows:
        if r["figure"] == figure and all(r.get(k) == v for k, v in match.items()):
            return float(r["p50_ms"])
    return None


def compare_ratios(rows: list[dict[str, Any]]) -> dict[str, float | None]:
    """The ratio claims of the comparison, from one run.

    Returns:
        ``tiny_over_seg_<backend>`` (YOLOv4-tiny p50 / seg p50), ``yolov4_rgb_over_depth_<backend>``
        (p50 ratio), ``yolov4_rgb_over_depth_macs`` (the analytic conv-cost ratio: only the first conv
        differs), ``ort_over_best_tiny`` (ORT's best YOLOv4-tiny p50 / the best row of the backend table).
    """
    out: dict[str, float | None] = {}
    seg = _p50(rows, "fig13", method="seg")
    for b in BACKENDS:
        tiny = _p50(rows, "fig13", method="yolov4-tiny", backend=b)
        out[f"tiny_over_seg_{b}"] = None if seg is None or tiny is None else tiny / seg
        d, r = _p50(rows, "fig14", backend=b, input="depth"), _p50(rows, "fig14", backend=b, input="rgb")
        out[f"yolov4_rgb_over_depth_{b}"] = None if d is None or r is None else r / d
    tb = [r for r in rows if r["figure"] == "tiny_backends"]
    d_macs = next((r.get("gmacs") for r in rows if r["figure"] == "fig14" and r.get("input") == "depth"), None)
    r_macs = next((r.get("gmacs") for r in rows if r["figure"] == "fig14" and r.get("input") == "rgb"), None)
    out["yolov4_rgb_over_depth_macs"] = None if not d_macs or not r_macs else r_macs / d_macs
    if tb:
        best = min(float(r["p50_ms"]) for r in tb)
        ort_best = min((float(r["p50_ms"]) for r in tb if r["backend"] == "ort"), default=None)
        out["ort_over_best_tiny"] = None if ort_best is None else ort_best / best
    return out


def run_compare(out_dir: str | os.PathLike[str], *, threads: int | None = None, timing: Timing | None = None,
                fig13_input: str = "rgb", classes: int = 1, seed: int = 0,
                sizes: Sequence[tuple[int, int]] = SWEEP_SIZES, sample: str = str(DEFAULT_SAMPLE),
                cfg_overrides: dict[str, str] | None = None, generated_dir: str | os.PathLike[str] | None = None,
                slow_timing: Timing | None = None, command: str | None = None,
                progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run Figs. 13 and 14, the size sweep and the backend/thread table; write tables and charts.

    Args:
        out_dir: destination folder.
        threads: YOLO thread count (default: usable CPUs).
        timing: timing rule of each row.
        fig13_input: YOLO input kind in Fig. 13.
        classes: 1 or 80.
        seed: weights seed.
        sizes: the input-size sweep.
        sample: the frame sample.
        cfg_overrides: other cfgs in a method's place (tests).
        generated_dir: where generated model files go.
        slow_timing: timing rule for rows expected to take > 100 ms per call (YOLOv4 above 128x96).
        command: the command line, recorded in the outputs.
        progress: called with each row's label before it runs.

    Returns:
        The result record written to ``compare.json``.
    """
    threads = threads or usable_cpus()
    timing = timing or Timing()
    slow_timing = slow_timing or replace(timing, warmup=min(2, timing.warmup), min_runs=min(10, timing.min_runs),
                                         min_time_s=min(timing.min_time_s, 3.0))
    smp = load_sample(sample)
    rows: list[dict[str, Any]] = []
    plan = compare_configs(threads=threads, fig13_input=fig13_input, classes=classes, seed=seed, sizes=sizes,
                           sample=sample, cfg_overrides=cfg_overrides)
    fig14_done: set[str] = set()
    for figure, cfg in plan:
        if figure == "fig14":
            # Depth vs RGB differ by 0.3 % of the work: time each backend's pair interleaved (paired).
            if cfg.backend in fig14_done:
                continue
            fig14_done.add(cfg.backend)
            pair = [c for f, c in plan if f == "fig14" and c.backend == cfg.backend]
            if progress:
                progress(f"fig14: {' vs '.join(c.label for c in pair)} (interleaved, {FIG14_ROUNDS} rounds)")
            rows += [{"figure": figure, **r}
                     for r in run_detect_interleaved(pair, timing, smp, generated_dir, rounds=FIG14_ROUNDS)]
            continue
        if progress:
            progress(f"{figure}: {cfg.label}")
        slow = cfg.method == "yolov4" and cfg.size[0] * cfg.size[1] > 128 * 96
        row = run_detect(cfg, slow_timing if slow else timing, smp, generated_dir)
        rows.append({"figure": figure, **row})
    ratios = compare_ratios(rows)
    config = {"threads": threads, "timing": asdict(timing), "slow_timing": asdict(slow_timing),
              "fig13_input": fig13_input, "classes": classes, "sizes": [f"{w}x{h}" for w, h in sizes],
              "sample": sample, "sample_frames": len(smp), "cfg_overrides": cfg_overrides or {}, "command": command}
    record = result_record("detect-compare", {"rows": rows, "ratios": ratios}, config=config, seed=seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "compare.json", record)
    write_tables(out, record)
    write_charts(out, record)
    return record


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 0.1 else f"{v:.3f}"
    return "" if v is None else str(v)


def write_tables(out: Path, record: dict[str, Any]) -> None:
    """``<figure>.csv`` and ``<figure>.md`` per figure, ``samples.csv`` (every timed call), ``summary.md``."""
    rows = record["results"]["rows"]
    figures = list(dict.fromkeys(r["figure"] for r in rows))
    for fig in figures:
        fig_rows = [r for r in rows if r["figure"] == fig]
        with open(out / f"{fig}.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(SUMMARY_COLUMNS)
            for r in fig_rows:
                w.writerow([r.get(c) for c in SUMMARY_COLUMNS])
        (out / f"{fig}.md").write_text(_markdown_table(fig_rows), encoding="utf-8")
    with open(out / "samples.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(("figure", "label", "call", "ms"))
        for r in rows:
            for i, ms in enumerate(r["samples_ms"]):
                w.writerow((r["figure"], r["label"], i, ms))
    m = record["machine"]
    cfg = record["config"]
    lines = ["# Detection latency (paper Figs. 13 and 14)", "",
             f"Machine: {m['cpu_model']}, {m['usable_cpus']} usable CPUs, {m['system']}, Python {m['python']}.",
             f"Versions: opencv {record['versions'].get('opencv-python-headless')}, onnxruntime "
             f"{record['versions'].get('onnxruntime')}, numpy {record['versions'].get('numpy')}.",
             f"Threads: {cfg['threads']}. Timing: {cfg['timing']}; YOLOv4 above 128x96: {cfg['slow_timing']}.",
             f"Frames: {cfg['sample']} ({cfg['sample_frames']} frames, one per call, cycling). Weights: seeded, "
             "untrained.", ""]
    if cfg.get("command"):
        lines += [f"Command: `{cfg['command']}`", ""]
    titles = {"fig13": "Fig. 13: detection methods on one frame", "fig14": "Fig. 14: YOLOv4 on depth vs RGB",
              "size_sweep": "Network input size sweep", "tiny_backends": "YOLOv4-tiny 128x96: backends and threads"}
    for fig in figures:
        lines += [f"## {titles.get(fig, fig)}", "", _markdown_table([r for r in rows if r["figure"] == fig]), ""]
    lines += ["## Ratios (same run)", ""]
    lines += [f"- {k}: {_fmt(v)}" for k, v in record["results"]["ratios"].items()]
    (out / "summary.md").write_text("\n".join(lines) + "\n", encoding="utf-8")


def _markdown_table(rows: list[dict[str, Any]]) -> str:
    cols = ("label", "input", "backend", "threads", "size", "gmacs", "n", "p50_ms", "p90_ms", "p99_ms", "mean_ms",
            "throughput_per_s")
    head = "| " + " | ".join(cols) + " |\n|" + "---|" * len(cols) + "\n"
    return head + "".join("| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |\n" for r in rows)


def write_charts(out: Path, record: dict[str, Any]) -> None:
    """Bar charts (PNG, matplotlib Agg): fig13.png, fig14.png, size_sweep.png, tiny_backends.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = record["results"]["rows"]

    def bars(fig: str, title: str, log: bool) -> None:
        fr = [r for r in rows if r["figure"] == fig]
        if not fr:
            return
        labels = [r["label"].replace("/", "\n") for r in fr]
        p50 = np.array([r["p50_ms"] for r in fr])
        lo = p50 - np.array([np.percentile(r["samples_ms"], 10) for r in fr])
        hi = np.array([r["p90_ms"] for r in fr]) - p50
        f, ax = plt.subplots(figsize=(max(5.0, 1.3 * len(fr)), 4.2))
        ax.bar(range(len(fr)), p50, yerr=[np.maximum(lo, 0), np.maximum(hi, 0)], capsize=4, color="#4477aa")
        for i, (v, top) in enumerate(zip(p50, p50 + np.maximum(hi, 0), strict=True)):
            ax.text(i, top * (1.08 if log else 1.02), f"{v:.3g}", ha="center", va="bottom", fontsize=8)
        ax.set_xticks(range(len(fr)))
        ax.set_xticklabels(labels, fontsize=7)
        ax.set_ylabel("latency per frame, ms (p50; bars p10-p90)")
        if log:
            ax.set_yscale("log")
        ax.set_title(title, fontsize=10)
        f.tight_layout()
        f.savefig(out / f"{fig}.png", dpi=120)
        plt.close(f)

    bars("fig13", "Fig. 13: seg mask vs YOLOv4-tiny vs YOLOv4 (one frame)", log=True)
    bars("fig14", "Fig. 14: YOLOv4 on depth vs RGB", log=False)
    bars("size_sweep", "Cost vs network input size", log=True)
    bars("tiny_backends", "YOLOv4-tiny 128x96: OpenCV DNN vs ONNX Runtime", log=False)


# ---------------------------------------------------------------------- backend agreement
def parity_report(cfg: DetectConfig, sample: FrameSample | None = None, conf_threshold: float = 0.1,
                  generated_dir: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """How closely OpenCV DNN (darknet files) and ONNX Runtime (the export) agree on the sample.

    Same weights, every frame of the sample, every box after NMS (the threshold is lowered so that the
    untrained weights give many boxes per frame), plus the raw head tensors.

    Args:
        cfg: a YOLO configuration (method, input, size, threads; the backend field is ignored).
        sample: frames (default: load ``cfg.sample``).
        conf_threshold: detection threshold of both detectors.
        generated_dir: where generated model files go.

    Returns:
        ``max_box_diff_px`` (over all boxes, matched as sets), ``max_top1_diff_px`` (the box ``detect``
        returns), ``reordered_boxes`` (positions where near-tied scores came out of NMS in another
        order), ``max_raw_abs_diff``, ``max_confidence_diff``, ``boxes_compared``, ``frames``,
        ``count_mismatches`` (frames where the two found a different number of boxes).
    """
    from ldvrl_runtime.detectors.darknet_yolo import DarknetYoloDetector
    from ldvrl_runtime.detectors.onnx_yolo import OnnxYoloDetector

    if cfg.method == "seg":
        raise ValueError("parity compares the two YOLO backends; choose --method yolov4-tiny or yolov4")
    sample = sample if sample is not None else load_sample(cfg.sample)
    files = model_files_for(replace(cfg, backend="ort"), generated_dir)
    cv = DarknetYoloDetector(files.cfg, files.weights, size=cfg.size, threads=cfg.threads,
                             conf_threshold=conf_threshold)
    ox = OnnxYoloDetector(files.onnx, size=cfg.size, intra_op_threads=cfg.threads, conf_threshold=conf_threshold)
    worst_px = worst_raw = worst_conf = worst_top1 = 0.0
    boxes = mismatches = reordered = 0
    frames = sample.frames(cfg.input)[: cfg.frames] if cfg.frames else sample.frames(cfg.input)
    for frame in frames:
        ra, rb = cv.raw_outputs(frame), ox.raw_outputs(frame)
        worst_raw = max([worst_raw] + [float(np.abs(a - b).max()) for a, b in zip(ra, rb, strict=True)])
        da, db = cv.postprocess(ra), ox.postprocess(rb)
        if len(da) != len(db):
            mismatches += 1
        if not da or not db:  # nothing to pair (a difference in count is counted above)
            continue
        a = np.array([d.as_box() for d in da], dtype=np.float64)
        b = np.array([d.as_box() for d in db], dtype=np.float64)
        ca = np.array([d.confidence for d in da])
        cb = np.array([d.confidence for d in db])
        # Set distance (symmetric Hausdorff over max-coordinate differences): boxes whose scores tie to
        # ~1e-6 may come out of NMS in a different order, so compare as sets, not position by position.
        dist = np.abs(a[:, None, :] - b[None, :, :]).max(axis=2)
        worst_px = max(worst_px, float(dist.min(axis=1).max()), float(dist.min(axis=0).max()))
        nearest = dist.argmin(axis=1)
        worst_conf = max(worst_conf, float(np.abs(ca - cb[nearest]).max()))
        n = min(len(a), len(b))
        reordered += int((np.abs(a[:n] - b[:n]).max(axis=1) > 1.0).sum())
        worst_top1 = max(worst_top1, float(np.abs(a[0] - b[0]).max()))
        boxes += len(a)
    return {"label": cfg.label.replace(f"/{cfg.backend}/", "/opencv-vs-ort/"), "frames": len(frames),
            "boxes_compared": boxes, "count_mismatches": mismatches, "max_box_diff_px": worst_px,
            "max_top1_diff_px": worst_top1, "reordered_boxes": reordered,
            "max_raw_abs_diff": worst_raw, "max_confidence_diff": worst_conf, "conf_threshold": conf_threshold,
            "weights": str(files.weights), "onnx": str(files.onnx)}
