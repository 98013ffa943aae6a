"""The paper-comparison plan of ``ldvrl-bench detect --compare``: Figs. 13 and 14, the input-size sweep and
the backend/thread table, run in one go, with the ratio claims computed from that one run.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from ldvrl_bench.bench.detect.config import BACKENDS, INPUTS, DetectConfig, Timing
from ldvrl_bench.bench.detect.report import write_charts, write_tables
from ldvrl_bench.bench.detect.timing import run_detect, run_detect_interleaved
from ldvrl_bench.bench.frames_sample import default_sample, load_sample
from ldvrl_runtime.fileio import write_json_atomic
from ldvrl_runtime.provenance import result_record, usable_cpus

#: Alternating rounds of the Fig. 14 depth/RGB pair.
FIG14_ROUNDS = 10
SWEEP_SIZES: tuple[tuple[int, int], ...] = ((128, 96), (256, 160), (416, 416))


def compare_configs(*, threads: int, fig13_input: str = "rgb", classes: int = 1, seed: int = 0,
                    sizes: Sequence[tuple[int, int]] = SWEEP_SIZES, sample: str | None = None,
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
    base: dict[str, Any] = {"threads": threads, "classes": classes, "seed": seed,
                            "sample": sample if sample is not None else str(default_sample())}

    def yolo(method: str, inp: str, backend: str, size: tuple[int, int] = (128, 96), t: int = threads,
             **opts: Any) -> DetectConfig:
        cfg = over.get(f"{method}:{inp}", over.get(method))
        return DetectConfig(method=method, input_kind=inp, backend=backend, size=size, cfg=cfg,
                            **{**base, "threads": t}, **opts)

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
                sizes: Sequence[tuple[int, int]] = SWEEP_SIZES, sample: str | None = None,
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
    sample = sample if sample is not None else str(default_sample())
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
