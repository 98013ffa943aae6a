"""THE generalisation suite: named test conditions, their seed sets, and the table / heat map they give.

A condition is an ``EnvConfig`` variant (field overrides on top of the run's own env config, or of the
defaults for a baseline) plus sensor wrappers (``sim/wrappers.py``); all are defined here, once, and
documented in docs/generalisation.md. Every policy flies every condition on the same env seeds.

Seeds. Training resets its env with even seeds (``ldvrl_runtime.seeds.train_env_seed``); the shipped
model was selected on evaluation seeds 0 and 1 (odd env seeds ``eval_env_seed(0 or 1, i)``). The suite
uses two more evaluation seeds, never used before: ``validation`` (evaluation seed 100: select models
and options on it) and ``test`` (evaluation seed 200: report on it, and only report). Episode i of a
set uses env seed ``eval_env_seed(seed, i)``; those are odd (never trained on) and, for fewer than
1,000,003 episodes, disjoint from each other and from seeds 0 and 1 (``tests/evaluation/test_suite.py``).
"""

from __future__ import annotations

import csv
import io
import json
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ldvrl_bench import ENV_ID
from ldvrl_bench.evaluation.evaluate import evaluate, format_ci
from ldvrl_bench.evaluation.pooling import _setting_of, pool_seeds, pooled_table
from ldvrl_bench.runs.config import RunConfig
from ldvrl_bench.runs.model_files import load_model
from ldvrl_bench.runs.rundir import model_file_of
from ldvrl_bench.sim.config import EnvConfig
from ldvrl_bench.sim.envs import env_id
from ldvrl_runtime.detectors.model_files import sha256_file
from ldvrl_runtime.fileio import atomic_open, write_json_atomic, write_text_atomic
from ldvrl_runtime.progress import JobProgress
from ldvrl_runtime.provenance import read_json_key
from ldvrl_runtime.seeds import eval_env_seeds

__all__ = ["CONDITIONS", "SEED_SETS", "SUITES", "Condition", "run_suite", "suite_conditions", "write_report"]


@dataclass(frozen=True)
class Condition:
    """One test condition.

    Attributes:
        name: its name in tables and on the command line.
        description: what it changes, in words.
        env_overrides: ``EnvConfig`` fields set on top of the flown env's config.
        wrappers: (wrapper name, keyword arguments) applied innermost first (``sim.wrappers.WRAPPERS``).
    """

    name: str
    description: str
    env_overrides: dict[str, Any] = field(default_factory=dict)
    wrappers: tuple[tuple[str, dict[str, Any]], ...] = ()


_CONDITION_LIST = (
    Condition("as-trained", "the training world: world 0, path 8L, 1.5 m/s, 40 obstacles"),
    Condition("new-worlds", "a new obstacle layout every episode", {"world_seed": None}),
    Condition("mirrored", "the mirrored path (8R: left and right turns swapped)", {"mirror_path": "always"}),
    Condition("speed-1.0", "target at 1.0 m/s", {"target_speed_mps": 1.0}),
    Condition("speed-2.0", "target at 2.0 m/s", {"target_speed_mps": 2.0}),
    Condition("speed-2.5", "target at 2.5 m/s", {"target_speed_mps": 2.5}),
    Condition("speed-change", "1.0 m/s, doubling to 2.0 m/s after step 20",
              {"target_speed_mps": 1.0, "speed_change_step": 20, "speed_change_factor": 2.0}),
    Condition("obstacles-x2", "80 obstacles instead of 40", {"n_obstacles": 80}),
    Condition("near-path", "80 obstacles, allowed within 0.5 m of the path (default 3 m)",
              {"n_obstacles": 80, "obstacle_clearance_m": 0.5}),
    Condition("on-path", "16 beams across the path, bottoms 1.9-3.2 m up (the target passes under)",
              {"path_overhangs": 16}),
    Condition("stereo-depth", "depth noise sigma = 0.005 z^2, 1% random and 50% edge holes reading 0 m",
              wrappers=(("stereo_depth", {}),)),
    Condition("box-noise", "box corners jittered by 2 px (sd), 5% of detections missed",
              wrappers=(("box_noise", {}),)),
    Condition("frame-drop", "10% of frames repeat the previous one", wrappers=(("frame_drop", {}),)),
    Condition("action-latency", "each action lands one step (0.5 s) late", wrappers=(("action_latency", {}),)),
)


#: Every condition by name, in table order.
CONDITIONS: dict[str, Condition] = {c.name: c for c in _CONDITION_LIST}


#: The suite's axes at their reference values: ``EnvConfig``'s defaults, the world the shipped model was trained
#: in (world 0, path 8L, 1.5 m/s fixed, always 40 obstacles 3 m off the path, no beams, no speed change). Every
#: condition starts from these, then ``--env-set``, then its own overrides, whatever env the flown run was trained in:
#: without them a domain-randomised run's "as-trained" would be its own randomised training distribution (new
#: worlds, both paths, 1.0-2.5 m/s) and its "speed-1.0" a jittered 0.57-1.43 m/s, not comparable to anyone's.
#: The run keeps its own camera, frame stack and action speeds (what its network was built for).
SUITE_AXES = ("world_seed", "mirror_path", "target_speed_mps", "speed_jitter", "speed_change_step",
              "speed_change_factor", "n_obstacles", "obstacle_jitter", "obstacle_clearance_m", "path_overhangs")


REFERENCE_ENV: dict[str, Any] = {name: getattr(EnvConfig(), name) for name in SUITE_AXES}


#: Named suites: their conditions and default episodes per condition.
SUITES: dict[str, tuple[tuple[str, ...], int]] = {
    "generalisation": (tuple(CONDITIONS), 50),
    "smoke": (("as-trained", "on-path", "box-noise", "action-latency"), 2),
}


#: The suite's evaluation seeds (see the module docstring); each disjoint from training and selection.
#: "validation2" is a second validation set, for a choice that the first's episodes have already informed:
#: choosing on seeds whose noise earlier choices were fitted to is not clean; "validation3" the same for a
#: choice that validation2 has informed, "validation4" for one that validation3 has informed. "test2" is a
#: second report-only set: a result read after several looks at one set is optimistic (adaptive reuse), so a
#: model the test seeds have judged before is confirmed once on seeds that no choice and no report has seen
#: (docs/generalisation.md, "Seeds", counts the looks each set has had). "test3"-"test5" are sealed splits
#: no one has read, for studies (``ldvrl_bench/studies``): each judges the one candidate its study chooses, and
#: a study's ledger refuses a second. "validation5" is the lightweight study's validation set (a choice among
#: distilled students on seeds no earlier choice has fitted); "test6" judged its first recipe, "test7" the
#: recipe it ships (``studies/specs/lightweight.toml``; docs/experiments/lightweight.md). "validation6" and
#: "test8" are the hold study's (``studies/specs/lightweight-hold.toml``): a choice among students trained with a
#: rule that validation5's slow-target episodes suggested is made on seeds that did not suggest it.
SEED_SETS: dict[str, tuple[int, ...]] = {"validation": (100,), "test": (200,), "validation2": (300,),
                                         "validation3": (400,), "validation4": (500,), "test2": (600,),
                                         "test3": (700,), "test4": (800,), "test5": (900,), "test6": (1000,),
                                         "validation5": (1100,), "test7": (1200,), "validation6": (1300,),
                                         "test8": (1400,)}


#: The report-only seed sets: never chosen on.
TEST_SPLITS = ("test", "test2", "test3", "test4", "test5", "test6", "test7", "test8")


#: The seed sets a model may be chosen on (every one but the test sets).
VALIDATION_SPLITS = tuple(k for k in SEED_SETS if k not in TEST_SPLITS)


#: Evaluation seeds that selected the shipped model (docs/agents.md): never a suite seed.
SELECTION_SEEDS = (0, 1)


def suite_conditions(name: str) -> tuple[list[Condition], int]:
    """The conditions and default episodes of suite ``name``; ValueError naming the valid suites."""
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r}: choose one of {sorted(SUITES)}")
    names, episodes = SUITES[name]
    return [CONDITIONS[n] for n in names], episodes


def suite_env_seeds(split: str, episodes: int) -> list[int]:
    """The env seeds of ``episodes`` episodes of seed set ``split`` (a name in ``SEED_SETS``)."""
    if split not in SEED_SETS:
        raise ValueError(f"unknown seed set {split!r}: choose one of {sorted(SEED_SETS)}")
    return eval_env_seeds(SEED_SETS[split], episodes)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "x"


def _flies_tracking_env(label: str, kind: str, env: str) -> bool:
    """Whether a suite source flies the tracking env (the reference world applies) or another (the toy task)."""
    if kind == "policy":
        return env_id(env) == ENV_ID

    _, rec = load_model(model_file_of(label))
    return env_id(RunConfig.from_dict(rec["run_config"]).env) == ENV_ID


def run_suite(suite: str, *, runs: Sequence[str | Path] = (), policies: Sequence[str] = (),
              episodes: int | None = None, split: str = "test", env: str = "uav",
              env_overrides: dict[str, Any] | None = None, n_boot: int = 10_000,
              out_dir: Path | None = None, log: Any = None,
              conditions: Sequence[str] | None = None,
              on_episode: Callable[[dict[str, Any]], None] | None = None,
              progress: bool = False) -> dict[str, Any]:
    """Fly every policy (runs and baselines) in every condition of ``suite``.

    Args:
        suite: a name in ``SUITES``.
        runs: run directories or ``.pt`` model files.
        policies: baseline names ("servo", "random").
        episodes: episodes per (policy, condition); default the suite's.
        split: "test" or "test2" (report) or a validation set (select: "validation", "validation2", ...,
            "validation4").
        env: env of the baselines (runs use their own).
        env_overrides: ``--env-set`` fields applied over ``REFERENCE_ENV`` and under every condition's own
            overrides.
        n_boot: bootstrap resamples.
        out_dir: where finished cells are kept (``cells/*.json``, written atomically): a rerun with the
            same ``out_dir``, configuration and model files (sha256) skips them, so an interrupted suite
            loses nothing and a retrained run is never reported with its old model's episodes.
        log: a text stream for one progress line per cell (default stderr; None-like False for none).
        conditions: fly only these conditions (names in ``CONDITIONS``, in this order) instead of the
            suite's own, e.g. the ablation's few validation conditions (``agents/ablation.py``).
        on_episode: called with each episode's record (with its "condition") as it finishes: what an
            interrupted suite keeps of the cell in flight.
        progress: also show the episodes as they finish on ``log`` (``JobProgress``: a bar on a terminal,
            else a line at least every ~10 s), since one cell can take minutes.

    Returns:
        {"suite", "split", "episodes", "conditions": [...], "policies": [...], "cells": [{"policy",
        "condition", "summary", "episodes"}]}.
    """
    suite_conds, default_episodes = suite_conditions(suite)
    if conditions is not None:
        unknown = [c for c in conditions if c not in CONDITIONS]
        if unknown or not conditions:
            raise ValueError(f"unknown condition(s) {unknown or list(conditions)}: choose from {list(CONDITIONS)}")
        suite_conds = [CONDITIONS[c] for c in conditions]
    n_ep = int(episodes or default_episodes)
    if n_ep < 1:
        raise ValueError(f"episodes must be >= 1, got {n_ep}")
    if split not in SEED_SETS:
        raise ValueError(f"unknown seed set {split!r}: choose one of {sorted(SEED_SETS)}")
    if not runs and not policies:
        raise ValueError("give at least one --run or --policy to fly the suite")
    stream = sys.stderr if log is None else log
    sources: list[tuple[str, str]] = [(str(r), "run") for r in runs] + [(p, "policy") for p in policies]
    base = dict(env_overrides or {})
    # a run's cells belong to its model file: retrained or re-shipped under the same path, it is flown again
    model_sha = {label: sha256_file(model_file_of(label)) for label, kind in sources if kind == "run"}
    cells: list[dict[str, Any]] = []
    total = len(sources) * len(suite_conds)
    bar = JobProgress(f"suite {suite}", total * n_ep, "episodes", stream=stream) if progress and stream else None

    def say(line: str) -> None:
        if bar is not None:
            bar.note(line)
        else:
            print(line, file=stream, flush=True)

    def finished(record: dict[str, Any]) -> None:
        if bar is not None:
            bar.update(1)
        if on_episode is not None:
            on_episode(record)

    try:
        for k, ((label, kind), cond) in enumerate(((s, c) for s in sources for c in suite_conds), start=1):
            reference = REFERENCE_ENV if _flies_tracking_env(label, kind, env) else {}  # the toy task has no axes
            overrides = {**reference, **base, **cond.env_overrides}
            # the effective overrides are in the key: a cell flown under other rules is flown again, not kept
            key = {"policy": label, "condition": cond.name, "episodes": n_ep, "split": split, "env": env,
                   "env_overrides": base, "condition_env": overrides, "n_boot": n_boot,
                   "model_sha256": model_sha.get(label)}
            cell_file = None if out_dir is None else out_dir / "cells" / f"{_slug(label)}__{cond.name}.json"
            if cell_file is not None and cell_file.is_file():
                try:
                    done = json.loads(cell_file.read_text())
                except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                    raise ValueError(f"{cell_file} is not a complete suite cell ({exc}); delete it to fly that "
                                     f"cell again") from None
                if not isinstance(done, dict):
                    raise ValueError(f"{cell_file} is not a suite cell (a JSON object with key and cell); delete it "
                                     f"to fly that cell again")
                if done.get("key") == json.loads(json.dumps(key, default=str)):
                    cells.append(done["cell"])
                    if stream:
                        say(f"[{k}/{total}] {label} / {cond.name}: done before, kept")
                    if bar is not None:
                        bar.update(n_ep)
                    continue
            t0 = time.perf_counter()
            res = evaluate([label] if kind == "run" else (), label if kind == "policy" else None, episodes=n_ep,
                           seeds=SEED_SETS[split], env=env, env_kwargs=overrides if kind == "policy" else None,
                           env_overrides=overrides if kind == "run" else None, wrappers=cond.wrappers,
                           n_boot=n_boot, on_episode=_tagged(finished, cond.name))
            cell = {"policy": label, "condition": cond.name, "summary": res["pooled"],
                    "episodes": res["episodes"], "seconds": time.perf_counter() - t0}
            cells.append(cell)
            if cell_file is not None:
                cell_file.parent.mkdir(parents=True, exist_ok=True)
                write_json_atomic(cell_file, {"key": key, "cell": cell})
            if stream:
                s = res["pooled"]
                lo, hi = s["success_rate_ci95"]
                say(f"[{k}/{total}] {label} / {cond.name}: success {s['success_rate']:.2f} [{lo:.2f}, {hi:.2f}] "
                    f"({n_ep} ep, {cell['seconds']:.0f} s)")
    finally:
        if bar is not None:
            bar.close()
    return {"suite": suite, "split": split, "episodes": n_ep, "seeds": list(SEED_SETS[split]),
            "conditions": [{"name": c.name, "description": c.description, "env_overrides": c.env_overrides,
                            "wrappers": [list(w) for w in c.wrappers]} for c in suite_conds],
            "policies": [s for s, _ in sources], "env_overrides": base, "cells": cells,
            "pooled": pool_seeds(cells, {label: setting for label, kind in sources if kind == "run"
                                         if (setting := _setting_of(label)) is not None}, n_boot)}


def _tagged(on_episode: Callable[[dict[str, Any]], None] | None,
            condition: str) -> Callable[[dict[str, Any]], None] | None:
    """``on_episode`` fed each record with its suite condition."""
    if on_episode is None:
        return None
    callback = on_episode

    def tagged(rec: dict[str, Any]) -> None:
        callback({**rec, "condition": condition})

    return tagged


#: Columns of the suite table: (header, summary metric).
TABLE_METRICS = (("success", "success_rate"), ("length", "mean_length"), ("return", "mean_return"),
                 ("collisions", "collision_rate"), ("losses", "lost_rate"))


def suite_csv(result: dict[str, Any]) -> str:
    """One row per (policy, condition): each metric's mean and 95% CI bounds."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["policy", "condition", "episodes", *(f"{m}{s}" for _, m in TABLE_METRICS
                                                     for s in ("", "_ci_lo", "_ci_hi"))])
    rows = [(c["policy"], c) for c in result["cells"]]
    rows += [(f"seeds pooled: {p['setting']}", p) for p in result.get("pooled", [])]
    for policy, c in rows:
        s = c["summary"]
        w.writerow([policy, c["condition"], s["episodes"],
                    *(f"{v:.4f}" for _, m in TABLE_METRICS for v in (s[m], *s[f"{m}_ci95"]))])
    return buf.getvalue()


def suite_markdown(result: dict[str, Any]) -> str:
    """A success table (conditions x policies) and one full table per policy, 95% CIs in brackets."""
    pols = result["policies"]
    by = {(c["policy"], c["condition"]): c["summary"] for c in result["cells"]}
    names = [c["name"] for c in result["conditions"]]
    lines = [f"Suite `{result['suite']}`, {result['split']} seeds {result['seeds']}, {result['episodes']} episodes "
             "per cell; mean [95% bootstrap CI].", "", "Success rate:", "",
             "| condition | " + " | ".join(pols) + " |", "|---|" + "---|" * len(pols)]
    for n in names:
        lines.append(f"| {n} | " + " | ".join(format_ci(by[(p, n)], "success_rate", 2) if (p, n) in by else "-"
                                                for p in pols) + " |")
    pooled = result.get("pooled", [])
    if pooled:
        lines += ["", "Success rate, seeds pooled (runs of one setting that differ only in their seed): all their "
                  "episodes, 95% bootstrap CI over episodes (it does not hold the spread between seeds: each run's "
                  "own rate follows in parentheses):", "", *pooled_table(pooled, names)]
    for p in pols:
        lines += ["", f"`{p}`:", "", "| condition | " + " | ".join(h for h, _ in TABLE_METRICS) + " |",
                  "|---|" + "---|" * len(TABLE_METRICS)]
        for n in names:
            if (p, n) in by:
                s = by[(p, n)]
                lines.append(f"| {n} | " + " | ".join(format_ci(s, m, 1 if m in ("mean_length", "mean_return") else 2)
                                                        for _, m in TABLE_METRICS) + " |")
    return "\n".join(lines) + "\n"


def suite_heatmap(result: dict[str, Any], path: Path) -> None:
    """PNG heat map of success rate, policies (rows) x conditions (columns), values written in."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np


    pols = result["policies"]
    names = [c["name"] for c in result["conditions"]]
    by = {(c["policy"], c["condition"]): c["summary"]["success_rate"] for c in result["cells"]}
    grid = np.array([[by.get((p, n), np.nan) for n in names] for p in pols], dtype=float)
    fig, ax = plt.subplots(figsize=(max(6.0, 2.5 + 0.75 * len(names)), 2.2 + 0.5 * len(pols)))
    im = ax.imshow(grid, vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right")
    ax.set_yticks(range(len(pols)), [Path(p).name for p in pols])
    for i in range(len(pols)):
        for j in range(len(names)):
            if not np.isnan(grid[i, j]):
                ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=8)
    fig.colorbar(im, ax=ax, label="success rate")
    ax.set_title(f"suite {result['suite']}: success rate ({result['split']} seeds, {result['episodes']} "
                 "episodes per cell)", fontsize=10)
    fig.tight_layout()
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)


def write_report(result: dict[str, Any], out_dir: Path, record: dict[str, Any]) -> list[Path]:
    """suite.md, suite.csv, suite.png and suite.json (``record``: the provenance envelope) in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / n for n in ("suite.md", "suite.csv", "suite.png", "suite.json")]
    write_text_atomic(paths[0], suite_markdown(result))
    write_text_atomic(paths[1], suite_csv(result))
    suite_heatmap(result, paths[2])
    write_json_atomic(paths[3], record)
    return paths


#: The metrics of a cell kept in a shipped model's sidecar (mean and 95% CI each).
EVALUATION_METRICS = ("success_rate", "mean_length", "mean_return", "collision_rate", "lost_rate")


def policy_evaluation(suite_json: Path, policy: str) -> dict[str, Any]:
    """One policy's suite result in the compact form a shipped model's sidecar keeps (``ship-agent``).

    Args:
        suite_json: a ``suite.json`` written by ``ldvrl-bench evaluate --suite``.
        policy: the policy's label in it (a run's path as given to ``--run``, or a baseline name).

    Returns:
        {"kind": "suite", "suite", "split", "seeds", "episodes", "source" (the file and its sha256),
        "conditions": {NAME: {METRIC: value, METRIC_ci95: [lo, hi], "episodes"}}, and "baselines": the
        other policies' success per condition, flown on the same episodes}.

    Raises:
        ValueError: the file is not a suite result, or ``policy`` is not one of its policies.
    """
    res = read_json_key(suite_json, "results", "suite result")
    if not isinstance(res, dict) or not isinstance(res.get("cells"), list) or "suite" not in res:
        raise ValueError(f"{suite_json} is not a suite result (ldvrl-bench evaluate --suite NAME --out DIR)")
    policies = [str(p) for p in res.get("policies", [])]
    if policy not in policies:
        raise ValueError(f"policy {policy!r} is not in {suite_json}: it holds {policies}")

    def compact(summary: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {"episodes": int(summary["episodes"])}
        for m in EVALUATION_METRICS:
            out[m] = summary[m]
            out[f"{m}_ci95"] = list(summary[f"{m}_ci95"])
        return out

    conditions = {c["condition"]: compact(c["summary"]) for c in res["cells"] if c["policy"] == policy}
    baselines: dict[str, dict[str, float]] = {}
    for c in res["cells"]:
        if c["policy"] != policy:
            baselines.setdefault(str(c["policy"]), {})[c["condition"]] = c["summary"]["success_rate"]
    return {"kind": "suite", "suite": res["suite"], "split": res["split"], "seeds": list(res["seeds"]),
            "episodes": int(res["episodes"]), "policy": policy,
            "source": {"file": str(suite_json), "sha256": sha256_file(suite_json)},
            "conditions": conditions, "baselines": baselines}
