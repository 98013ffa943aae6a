"""Training curves of the paper's Figs. 8-11: average episode length and return per epoch (episode).

Runs are grouped by their exact configuration (algo, input, every agent setting, the env config and its
wrappers; labelled by preset, encoder, input and a reward other than ours, plus a short hash when two
groups share a label); each curve is the mean over the group's seeds of
the per-run moving average (``window`` episodes, the paper's "average" per epoch), drawn beside each
seed's own curve (thin lines) with a 95% band over seeds: the percentile bootstrap of the mean over
seeds (resampling whole seeds), which, unlike a Student-t band over 3 seeds, never leaves the range
the curves can take (an episode length of 1-50 stays inside 1-50). No band for a single seed. PNGs are
written with matplotlib's Agg backend, plus ``curves_summary.csv`` / ``.md`` tables.
"""

from __future__ import annotations

import csv
import os
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from ldvrl_bench.runs.rundir import distinct_labels, run_setting
from ldvrl_runtime.fileio import atomic_open, write_text_atomic
from ldvrl_runtime.provenance import read_json_key


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average (the first points average what exists so far)."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    c = np.cumsum(np.insert(np.asarray(x, dtype=np.float64), 0, 0.0))
    n = np.arange(1, len(x) + 1)
    lo = np.maximum(0, n - window)
    return (c[n] - c[lo]) / (n - lo)


def load_run(run_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """A run's config and per-episode arrays (length, return, success)."""
    d = Path(run_dir)
    cfg_p, csv_p = d / "config.json", d / "episodes.csv"
    for p in (cfg_p, csv_p):
        if not p.is_file():
            raise ValueError(f"{d} is not a training run: {p} does not exist")
    cfg = read_json_key(cfg_p, "config", "run config")
    with open(csv_p, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"run {d} has no finished episodes in {csv_p}")
    run = cfg["run"]
    agent = cfg["agent"]
    key, label = run_setting(cfg)
    return {
        "dir": str(d), "algo": run["algo"], "seed": run["seed"], "preset": agent.get("preset", "?"),
        "encoder": agent["network"]["encoder"], "input": run["input_kind"],
        # the env is part of the setting: a domain-randomised or other-reward run is not a seed of a default one
        "config_key": key, "label": label,
        "length": np.array([float(r["length"]) for r in rows]),
        "return": np.array([float(r["return"]) for r in rows]),
        "success": np.array([float(r["success"]) for r in rows]),
    }


def group_label(run: dict[str, Any]) -> str:
    return str(run["label"])


def band(curves: list[np.ndarray], n_boot: int = 2_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over runs and its 95% percentile-bootstrap band (curves cut to the shortest).

    Whole runs (seeds) are resampled with replacement, ``n_boot`` times from ``seed``; each resample's
    mean curve is a mean of real curves, so the band lies between the lowest and the highest curve at
    every epoch, inside the range the metric can take. With 3 seeds it is a rough band (27 distinct
    resamples): the thin per-seed curves drawn beside it show the spread itself.
    """
    n = min(len(c) for c in curves)
    m = np.stack([c[:n] for c in curves])
    mean = m.mean(axis=0)
    if len(curves) < 2:
        return mean, mean, mean
    rng = np.random.default_rng(seed)
    means = m[rng.integers(0, len(curves), size=(n_boot, len(curves)))].mean(axis=1)  # (n_boot, n)
    lo, hi = np.percentile(means, [2.5, 97.5], axis=0)
    return mean, lo, hi


def plot_runs(run_dirs: list[str | os.PathLike[str]], out_dir: str | os.PathLike[str],
              window: int = 10, success_steps: int | None = None) -> dict[str, Any]:
    """Write the Figs. 8-11 equivalents (and a DQN-vs-DDPG overlay) for ``run_dirs`` into ``out_dir``.

    Args:
        run_dirs: training run directories.
        out_dir: where the PNGs and tables go.
        window: moving-average window in episodes.
        success_steps: draw this episode length as a reference line (the env's success length).

    Returns:
        {"figures": [paths], "groups": [per-group table rows]}.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not run_dirs:
        raise ValueError("plot needs at least one run directory")
    runs = [load_run(r) for r in run_dirs]
    by_config: dict[str, list[dict[str, Any]]] = defaultdict(list)  # seeds of one exact configuration
    for r in runs:
        by_config[r["config_key"]].append(r)
    labels = distinct_labels([(key, group_label(m[0])) for key, m in by_config.items()])
    groups: dict[str, list[dict[str, Any]]] = dict(zip(labels, by_config.values(), strict=True))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: list[str] = []
    fig_numbers = {("dqn", "length"): 8, ("ddpg", "length"): 9, ("dqn", "return"): 10, ("ddpg", "return"): 11}
    titles = {"length": "Average episode length", "return": "Average return"}

    def draw(ax: Any, label: str, members: list[dict[str, Any]], metric: str) -> None:
        curves = [moving_average(r[metric], window) for r in members]
        mean, lo, hi = band(curves)
        x = np.arange(1, len(mean) + 1)
        line = ax.plot(x, mean, lw=1.8, label=f"{label}, {len(members)} seed(s): mean, seeds, 95% bootstrap")[0]
        if len(members) > 1:
            for c in curves:  # each seed thinly, beside the mean
                ax.plot(np.arange(1, len(c) + 1), c, lw=0.6, alpha=0.45, color=line.get_color())
            ax.fill_between(x, lo, hi, alpha=0.2, color=line.get_color())

    for (algo, metric), num in fig_numbers.items():
        members_by_label = {k: v for k, v in groups.items() if v[0]["algo"] == algo}
        if not members_by_label:
            continue
        fig, ax = plt.subplots(figsize=(7, 4))
        for label, members in members_by_label.items():
            draw(ax, label, members, metric)
        if metric == "length" and success_steps:
            ax.axhline(success_steps, ls="--", lw=0.8, color="grey", label=f"success length ({success_steps})")
        ax.set_xlabel("epoch (training episode)")
        ax.set_ylabel(f"{titles[metric].lower()} ({window}-episode moving average)")
        ax.set_title(f"Fig. {num} equivalent: {titles[metric]} of {algo.upper()}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        p = out / f"fig{num}_{algo}_{metric}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=120)
        plt.close(fig)
        figures.append(str(p))
    if {g[0]["algo"] for g in groups.values()} == {"dqn", "ddpg"}:
        fig, axes = plt.subplots(1, 2, figsize=(12, 4))
        for ax, metric in zip(axes, ("length", "return"), strict=True):
            for label, members in groups.items():
                draw(ax, label, members, metric)
            ax.set_xlabel("epoch (training episode)")
            ax.set_title(f"{titles[metric]}: DQN vs DDPG")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        p = out / "dqn_vs_ddpg.png"
        fig.tight_layout()
        fig.savefig(p, dpi=120)
        plt.close(fig)
        figures.append(str(p))

    table = []
    for label, members in groups.items():
        n = min(len(r["length"]) for r in members)
        last = slice(max(0, n - 50), n)
        succ_ma = np.mean([moving_average(r["success"][:n], window) for r in members], axis=0)
        reach = np.flatnonzero(succ_ma >= 0.9)
        table.append({
            "group": label, "seeds": len(members), "episodes": n,
            "mean_length_last_50": float(np.mean([r["length"][last].mean() for r in members])),
            "mean_return_last_50": float(np.mean([r["return"][last].mean() for r in members])),
            "success_rate_last_50": float(np.mean([r["success"][last].mean() for r in members])),
            "first_epoch_success_ma_ge_0.9": int(reach[0]) + 1 if reach.size else None,
        })
    with atomic_open(out / "curves_summary.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    md = ["| " + " | ".join(table[0]) + " |", "|" + "---|" * len(table[0])]
    for row in table:
        md.append("| " + " | ".join(f"{v:.3g}" if isinstance(v, float) else str(v) for v in row.values()) + " |")
    write_text_atomic(out / "curves_summary.md", "\n".join(md) + "\n")
    return {"figures": figures, "groups": table}
