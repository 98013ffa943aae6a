"""Report writing of ``detect --compare``: per-figure CSV and Markdown tables, every sample, a summary and
bar charts (matplotlib, Agg). Every file is written atomically.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from ldvrl_runtime.fileio import atomic_open, write_text_atomic

SUMMARY_COLUMNS = ("figure", "label", "method", "input", "backend", "threads", "size", "gmacs", "n", "p50_ms",
                   "p90_ms", "p99_ms", "mean_ms", "std_ms", "min_ms", "max_ms", "throughput_per_s", "timed_frames",
                   "detected_frames", "frames")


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
        with atomic_open(out / f"{fig}.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(SUMMARY_COLUMNS)
            for r in fig_rows:
                w.writerow([r.get(c) for c in SUMMARY_COLUMNS])
        write_text_atomic(out / f"{fig}.md", _markdown_table(fig_rows))
    with atomic_open(out / "samples.csv", "w", newline="", encoding="utf-8") as fh:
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
    write_text_atomic(out / "summary.md", "\n".join(lines) + "\n")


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
        with atomic_open(out / f"{fig}.png", "wb") as fh:
            f.savefig(fh, format="png", dpi=120)
        plt.close(f)

    bars("fig13", "Fig. 13: seg mask vs YOLOv4-tiny vs YOLOv4 (one frame)", log=True)
    bars("fig14", "Fig. 14: YOLOv4 on depth vs RGB", log=False)
    bars("size_sweep", "Cost vs network input size", log=True)
    bars("tiny_backends", "YOLOv4-tiny 128x96: OpenCV DNN vs ONNX Runtime", log=False)
