"""THE single-factor ablation of the DQN presets: which departure from the paper makes DQN learn?

The tuned preset changes several settings of the paper preset at once (:func:`preset_changes` finds them
by comparing the two configs field by field, so a preset edit updates the ablation). The plan:

* ``paper`` and ``tuned``: the two presets themselves;
* ``paper+FIELD``: each change of the tuned preset applied alone on top of the paper preset;
* ``tuned-FIELD``: each change removed from the tuned preset (the paper's value put back);
* ``tuned+OPTION``: each of the new options (:data:`NEW_OPTIONS`: n-step returns, a dueling head)
  added to the tuned preset;

each trained by the training loop as ``ldvrl-bench train`` would (the plan's commands are the exact argument lists that
:func:`run_plan` executes) for a shorter budget than the presets' 400 episodes.

**Budget** (``DEFAULT_EPISODES`` = 250). The recorded tuned runs (docs/agents.md, Results) rise from
~20-step to ~45-50-step episodes between epochs 100 and 220, and their 3-seed mean training success first
reaches 0.9 at epoch 216; the paper preset stays at ~20-25 steps for all 400. A run stopped at 200 is still
mid-rise, so a variant that learns like the tuned preset and one that learns 20% slower look alike; 250
is 34 episodes past the tuned runs' 0.9 point, at ~45% of the 400-episode cost (the first 250 episodes
hold an estimated ~7,400 of a learning run's ~16,700 steps). **The exploration schedule is kept**: the presets decay
epsilon over a fraction of the run's episodes written for 400 (tuned 0.3: episode 120; paper 0.5:
episode 200), so every run of the plan sets ``exploration_fraction`` to ``fraction * 400 / episodes``
(capped at 1): a 250-episode run then explores exactly like the first 250 episodes of the 400-episode
run of the same config, seeds included, and the ``exploration_fraction`` factor itself stays
"epsilon at 0.05 by episode 120 vs 200". Validation, not training, decides: :func:`report` flies each
finished run on the suite's validation seeds (evaluation seed 100, never a training or test seed).
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from ldvrl_bench.agents.dqn import DQNConfig
from ldvrl_bench.evaluation.evaluate import format_ci, summarize
from ldvrl_bench.evaluation.suite import CONDITIONS, SEED_SETS, TABLE_METRICS, run_suite
from ldvrl_bench.runs.config import apply_agent_overrides, new_run_configs, parse_assignments
from ldvrl_bench.runs.rundir import is_run_directory, resumed_run_configs
from ldvrl_bench.training.loop import train
from ldvrl_runtime.detectors.model_files import sha256_file
from ldvrl_runtime.fileio import atomic_open, write_json_atomic, write_text_atomic
from ldvrl_runtime.provenance import read_json_key, result_record

#: The episode count the presets' schedules were written for (docs/agents.md: 400 epochs, paper 4.8).
REFERENCE_EPISODES = 400
#: The ablation's shorter budget (see the module doc for the argument).
DEFAULT_EPISODES = 250
#: The new DQN options, each added alone to the tuned preset (``--set`` values).
NEW_OPTIONS: dict[str, dict[str, Any]] = {"n_step": {"n_step": 3}, "dueling": {"dueling": True}}
#: The conditions the report flies (``agents/suite.py``): the training world and three it has not seen.
REPORT_CONDITIONS = ("as-trained", "new-worlds", "mirrored", "speed-2.0")
#: Validation episodes per (run, condition) in the report.
REPORT_EPISODES = 30
PLAN_FILE = "plan.json"


def _flat(cfg: DQNConfig) -> dict[str, Any]:
    """The config's fields as ``--set`` keys: ``field`` and ``network.field``."""
    out: dict[str, Any] = {}
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if f.name == "network":
            out.update({f"network.{g.name}": getattr(v, g.name) for g in fields(v)})
        else:
            out[f.name] = v
    return out


#: The order of the changes in the plan and its tables (docs/agents.md's preset table); others follow.
CHANGE_ORDER = ("learning_rate", "double_dqn", "loss", "max_grad_norm", "target_update_interval",
                "exploration_fraction", "network.head_hidden", "precision")


def preset_changes() -> list[tuple[str, Any, Any]]:
    """(``--set`` key, paper value, tuned value) of every setting the tuned preset changes."""
    paper, tuned = _flat(DQNConfig.paper()), _flat(DQNConfig.tuned())
    keys = [k for k in paper if k != "preset" and paper[k] != tuned[k]]
    keys.sort(key=lambda k: CHANGE_ORDER.index(k) if k in CHANGE_ORDER else len(CHANGE_ORDER))
    return [(k, paper[k], tuned[k]) for k in keys]


def set_value(value: Any) -> str:
    """A config value as ``--set`` writes it (JSON: true, null, [256], 0.00025; strings bare)."""
    return value if isinstance(value, str) else json.dumps(list(value) if isinstance(value, tuple) else value)


@dataclass(frozen=True)
class Variant:
    """One configuration of the ablation.

    Attributes:
        name: ``paper``, ``tuned``, ``paper+FIELD``, ``tuned-FIELD`` or ``tuned+OPTION``.
        group: "preset", "added to paper", "removed from tuned" or "new option".
        preset: the preset it starts from.
        overrides: ``--set`` fields on top of the preset (before the schedule scaling).
        change: the change in words, for tables.
    """

    name: str
    group: str
    preset: str
    overrides: dict[str, Any]
    change: str


def variants(new_options: dict[str, dict[str, Any]] | None = None) -> list[Variant]:
    """The presets, each change alone on paper, each removed from tuned, each new option on tuned."""
    out = [Variant("paper", "preset", "paper", {}, "the paper preset"),
           Variant("tuned", "preset", "tuned", {}, "the tuned preset")]
    changes = preset_changes()
    for key, p, t in changes:
        short = key.split(".")[-1]
        out.append(Variant(f"paper+{short}", "added to paper", "paper", {key: t},
                           f"{key} {set_value(p)} -> {set_value(t)}"))
    for key, p, t in changes:
        short = key.split(".")[-1]
        out.append(Variant(f"tuned-{short}", "removed from tuned", "tuned", {key: p},
                           f"{key} {set_value(t)} -> {set_value(p)}"))
    for name, opts in (NEW_OPTIONS if new_options is None else new_options).items():
        words = ", ".join(f"{k}={set_value(v)}" for k, v in opts.items())
        out.append(Variant(f"tuned+{name}", "new option", "tuned", dict(opts), f"tuned + {words}"))
    return out


def scaled_exploration_fraction(fraction: float, episodes: int) -> float:
    """``fraction`` of a 400-episode run, as a fraction of ``episodes`` (capped at 1): the same epsilon per
    episode for the episodes both runs have."""
    return min(1.0, fraction * REFERENCE_EPISODES / episodes)


@dataclass(frozen=True)
class PlannedRun:
    """One training run of the plan: a variant at one seed, and the ``ldvrl-bench`` arguments that train it."""

    name: str
    variant: Variant
    seed: int
    out: Path
    argv: tuple[str, ...]
    options: dict[str, Any]
    """the same run as keyword arguments of :func:`ldvrl_bench.runs.config.new_run_configs`"""

    @property
    def command(self) -> str:
        return shlex.join(("ldvrl-bench", *self.argv))


@dataclass(frozen=True)
class Plan:
    """The whole ablation: its runs and the settings they share."""

    out: Path
    episodes: int
    seeds: tuple[int, ...]
    env: str
    env_set: tuple[str, ...]
    agent_set: tuple[str, ...]
    runs: tuple[PlannedRun, ...]

    def to_dict(self) -> dict[str, Any]:
        """What ``plan.json`` records (compared on every rerun: a folder holds one ablation)."""
        return {"episodes": self.episodes, "seeds": list(self.seeds), "env": self.env, "env_set": list(self.env_set),
                "set": list(self.agent_set), "reference_episodes": REFERENCE_EPISODES,
                "runs": [{"name": r.name, "variant": r.variant.name, "group": r.variant.group,
                          "change": r.variant.change, "seed": r.seed, "argv": list(r.argv)} for r in self.runs]}

    def key(self) -> dict[str, Any]:
        """What makes two plans the same ablation: the options and the runs, not the folder's spelling."""
        d = self.to_dict()
        d["runs"] = [{k: v for k, v in r.items() if k != "argv"} for r in d["runs"]]
        return d

    def run_named(self, name: str) -> PlannedRun:
        for r in self.runs:
            if name in (r.name, r.variant.name):
                return r
        raise ValueError(f"--only {name!r} is not a run of this plan: choose one of {[r.name for r in self.runs]}")


def make_plan(out: Path, *, episodes: int = DEFAULT_EPISODES, seeds: Sequence[int] = (0,), env: str = "uav",
              env_set: Sequence[str] = (), agent_set: Sequence[str] = (),
              new_options: dict[str, dict[str, Any]] | None = None) -> Plan:
    """The plan's runs, ``out/VARIANT-sSEED`` each.

    Args:
        out: the ablation folder.
        episodes: training episodes per run.
        seeds: training seeds (one run per variant and seed).
        env: ``train --env`` (``toy`` for a quick check of the tooling).
        env_set: ``--env-set`` arguments given to every run.
        agent_set: extra ``--set`` arguments given to every run before the variant's own (e.g. a smaller
            replay for a toy check); a field the variant sets is refused.
        new_options: the options added to the tuned preset (default :data:`NEW_OPTIONS`).

    Raises:
        ValueError: a bad episode count or seed, or an ``agent_set`` field the ablation varies.
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"--episodes must be an integer >= 1, got {episodes!r}")
    if not seeds or any(s < 0 for s in seeds):
        raise ValueError(f"--seeds must name seeds >= 0, got {list(seeds)!r}")
    extra = parse_assignments(list(agent_set), "--set")
    all_variants = variants(new_options)
    varied = {k for v in all_variants for k in v.overrides} | {"exploration_fraction", "preset"}
    clash = sorted(varied & set(extra))
    if clash:
        raise ValueError(f"--set {', '.join(clash)}: the ablation sets {'it' if len(clash) == 1 else 'them'} "
                         f"itself; the fields it varies are {sorted(varied)}")
    runs = []
    for v in all_variants:
        base = DQNConfig.preset_named(v.preset)
        cfg = apply_agent_overrides(base, {**extra, **v.overrides})  # checks every value now, not mid-run
        overrides = {**v.overrides, "exploration_fraction": scaled_exploration_fraction(cfg.exploration_fraction,
                                                                                         episodes)}
        sets = [*agent_set, *(f"{k}={set_value(val)}" for k, val in overrides.items())]
        for seed in seeds:
            name = f"{v.name}-s{seed}"
            argv = ["train", "--algo", "dqn", "--preset", v.preset, "--episodes", str(episodes), "--seed", str(seed),
                    "--out", str(out / name)]
            if env != "uav":
                argv += ["--env", env]
            for item in env_set:
                argv += ["--env-set", item]
            for item in sets:
                argv += ["--set", item]
            options = {"algo": "dqn", "preset": v.preset, "episodes": episodes, "seed": int(seed), "env": env,
                       "env_set": tuple(env_set), "agent_set": tuple(sets)}
            runs.append(PlannedRun(name, v, int(seed), out / name, (*argv, "--no-progress"), options))
    return Plan(out, episodes, tuple(int(s) for s in seeds), env, tuple(env_set), tuple(agent_set), tuple(runs))


# ------------------------------------------------------------------------------------------- running


def run_state(run: PlannedRun, episodes: int) -> str:
    """"done" (summary.json of a complete run of ``episodes``), "resume" (a checkpoint to continue from),
    "restart" (a run killed before its first checkpoint) or "new"."""
    summary = run.out / "summary.json"
    if summary.is_file():
        res = read_json_key(summary, "results", "run summary")
        if res.get("complete") and int(res.get("episodes", -1)) == episodes:
            return "done"
    if (run.out / "checkpoints" / "LATEST").is_file():
        return "resume"
    return "restart" if run.out.exists() and is_run_directory(run.out) else "new"


def check_out(out: Path, plan: Plan) -> None:
    """Refuse an ``out`` that is a file, holds something other than an ablation, or holds another plan."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file: it names the ablation's folder")
    plan_file = out / PLAN_FILE
    if plan_file.is_file():
        theirs = read_json_key(plan_file, "config", "ablation plan")
        if not isinstance(theirs, dict) or not isinstance(theirs.get("runs"), list):
            raise ValueError(f"ablation plan is corrupt or truncated: {plan_file} (no runs)")
        theirs = {**theirs, "runs": [{k: v for k, v in r.items() if k != "argv"} for r in theirs["runs"]]}
        if theirs != json.loads(json.dumps(plan.key())):
            raise ValueError(f"{out} holds another ablation ({plan_file}: --episodes {theirs.get('episodes')}, "
                             f"--seeds {theirs.get('seeds')}, --env {theirs.get('env')}): rerun it with the same "
                             f"options, or choose another --out")
    elif out.is_dir() and any(out.iterdir()):
        raise ValueError(f"--out {out} is a non-empty folder that holds no ablation ({PLAN_FILE}): choose a new one")


def run_plan(plan: Plan, only: Sequence[str] = (), log: Any = None) -> list[dict[str, Any]]:
    """Train the plan's runs one at a time; finished ones are skipped, an interrupted one resumes.

    A run killed before its first checkpoint (nothing to resume from) is moved aside to
    ``NAME.incomplete-K`` and started again; nothing is deleted.

    Args:
        plan: the plan (:func:`make_plan` or :func:`read_plan`).
        only: names of the runs to visit (default all, in plan order).
        log: a text stream for one line per run (default stderr; False for none).

    Returns:
        One {"name", "state" (before), "seconds"} per run visited.
    """
    stream = sys.stderr if log is None else log

    def say(msg: str) -> None:
        if stream:
            print(msg, file=stream, flush=True)

    selected = [plan.run_named(n) for n in only] if only else list(plan.runs)
    check_out(plan.out, plan)
    plan.out.mkdir(parents=True, exist_ok=True)
    if not (plan.out / PLAN_FILE).is_file():
        write_json_atomic(plan.out / PLAN_FILE, result_record("ablation-plan", {"status": "planned"},
                                                              config=plan.to_dict()))
    visited = []
    for k, run in enumerate(selected, start=1):
        state = run_state(run, plan.episodes)
        t0 = time.perf_counter()
        if state == "done":
            say(f"[{k}/{len(selected)}] {run.name}: done before, kept")
        else:
            if state == "restart":
                n = 1
                while run.out.with_name(f"{run.out.name}.incomplete-{n}").exists():
                    n += 1
                aside = run.out.with_name(f"{run.out.name}.incomplete-{n}")
                run.out.rename(aside)
                say(f"[{k}/{len(selected)}] {run.name}: no checkpoint to resume from, moved to {aside.name}")
            argv = (["train", "--out", str(run.out), "--resume", "--episodes", str(plan.episodes), "--no-progress"]
                    if state == "resume" else list(run.argv))
            say(f"[{k}/{len(selected)}] {run.name}: {'resuming' if state == 'resume' else 'training'}: "
                f"{shlex.join(('ldvrl-bench', *argv))}")
            if state == "resume":
                train(*resumed_run_configs(run.out, plan.episodes), run.out, resume=True, progress=False)
            else:
                train(*new_run_configs(**run.options), run.out, progress=False)
        visited.append({"name": run.name, "state": state, "seconds": time.perf_counter() - t0})
    return visited


def read_plan(directory: Path) -> Plan:
    """The plan recorded in ``directory/plan.json`` (as :func:`make_plan` builds it again from its options)."""
    p = directory / PLAN_FILE
    if not p.is_file():
        raise ValueError(f"{directory} is not an ablation folder: it has no {PLAN_FILE} (made by ablation run)")
    cfg = read_json_key(p, "config", "ablation plan")
    try:
        plan = make_plan(directory, episodes=int(cfg["episodes"]), seeds=[int(s) for s in cfg["seeds"]],
                         env=str(cfg["env"]), env_set=list(cfg["env_set"]), agent_set=list(cfg["set"]))
    except (KeyError, TypeError) as e:
        raise ValueError(f"ablation plan is corrupt or truncated: {p} ({e})") from e
    recorded = [r["name"] for r in cfg.get("runs", [])]
    if recorded != [r.name for r in plan.runs]:
        raise ValueError(f"{p} lists other runs than this version's plan would ({len(recorded)} vs {len(plan.runs)}): "
                         f"its presets or options have changed since it was made")
    return plan


# ------------------------------------------------------------------------------------------- report


def _summary_of(run: PlannedRun) -> dict[str, Any]:
    return dict(read_json_key(run.out / "summary.json", "results", "run summary"))


def report(directory: Path, *, out: Path | None = None, conditions: Sequence[str] = REPORT_CONDITIONS,
           episodes: int = REPORT_EPISODES, n_boot: int = 10_000, log: Any = None) -> dict[str, Any]:
    """Fly every finished run of the ablation in ``directory`` through ``conditions`` on the validation seeds
    and write ``ablation.md`` / ``.csv`` / ``.png`` / ``.json`` to ``out`` (default ``directory/report``).

    Cells are kept per run and model file (``out/cells/RUN-SHA/``, written atomically by the suite): a rerun
    flies only what is new, and a run whose model changed is flown again.

    Returns:
        {"variants": [one row per variant: its runs, training summary and per-condition pooled summaries],
        "unfinished": [run names], "conditions", "episodes", "split": "validation"}.
    """
    unknown = [c for c in conditions if c not in CONDITIONS]
    if unknown or not conditions:
        raise ValueError(f"unknown condition(s) {unknown or list(conditions)}: choose from {list(CONDITIONS)}")
    plan = read_plan(directory)
    out = out or directory / "report"
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    finished = [r for r in plan.runs if run_state(r, plan.episodes) == "done"]
    unfinished = [r.name for r in plan.runs if r not in finished]
    if not finished:
        raise ValueError(f"{directory} has no finished run yet ({len(unfinished)} planned): run `ldvrl-bench "
                         f"ablation run --out {directory}` first")
    records: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for r in finished:
        model = r.out / "model.pt"
        cells_dir = out / "cells" / f"{r.name}-{sha256_file(model)[:12]}"
        res = run_suite("generalisation", runs=[str(r.out)], episodes=episodes, split="validation", env=plan.env,
                        n_boot=n_boot, out_dir=cells_dir, log=log, conditions=list(conditions))
        for cell in res["cells"]:
            records.setdefault(r.variant.name, {}).setdefault(cell["condition"], []).extend(cell["episodes"])
    rows = []
    by_variant = {v.name: v for v in (r.variant for r in plan.runs)}
    for name, per_cond in records.items():
        v = by_variant[name]
        runs = [r for r in finished if r.variant.name == name]
        sums = [_summary_of(r) for r in runs]
        rows.append({
            "variant": name, "group": v.group, "change": v.change, "seeds": [r.seed for r in runs],
            "train_success_last_50": sum(s["success_rate_last_50"] or 0.0 for s in sums) / len(sums),
            "train_length_last_50": sum(s["mean_length_last_50"] or 0.0 for s in sums) / len(sums),
            "train_minutes": sum(s["time_s"]["wall_s"] for s in sums) / 60.0 / len(sums),
            "conditions": {c: summarize(per_cond[c], n_boot=n_boot) for c in conditions if c in per_cond},
        })
    result = {"split": "validation", "seeds": list(SEED_SETS["validation"]), "episodes": episodes,
              "training_episodes": plan.episodes, "conditions": list(conditions), "variants": rows,
              "unfinished": unfinished}
    config = {"ablation": str(directory), "conditions": list(conditions), "episodes": episodes, "n_boot": n_boot,
              "plan": plan.to_dict()}
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "ablation.md", report_markdown(result))
    write_text_atomic(out / "ablation.csv", report_csv(result))
    report_png(result, out / "ablation.png")
    write_json_atomic(out / "ablation.json", result_record("ablation-report", result, config=config,
                                                           seed=SEED_SETS["validation"][0]))
    return result


def report_markdown(result: dict[str, Any]) -> str:
    """One row per variant: the change, training's last-50 success and length, validation success per condition."""
    conds = result["conditions"]
    lines = [f"Single-factor DQN ablation: {result['training_episodes']} training episodes per run; validation seeds "
             f"{result['seeds']}, {result['episodes']} episodes per run and condition; success rate [95% bootstrap "
             "CI], seeds pooled.", "",
             "| variant | change | seeds | training success (last 50) | training length (last 50) | "
             + " | ".join(conds) + " |", "|---|---|---|---|---|" + "---|" * len(conds)]
    for r in result["variants"]:
        cells = [format_ci(r["conditions"][c]) if c in r["conditions"] else "-" for c in conds]
        lines.append(f"| {r['variant']} | {r['change']} | {','.join(map(str, r['seeds']))} | "
                     f"{r['train_success_last_50']:.2f} | {r['train_length_last_50']:.1f} | "
                     + " | ".join(cells) + " |")
    if result["unfinished"]:
        lines += ["", f"Not finished yet (not in the table): {', '.join(result['unfinished'])}."]
    return "\n".join(lines) + "\n"


def report_csv(result: dict[str, Any]) -> str:
    """One row per (variant, condition): every metric's mean and 95% CI bounds, plus the training summary."""
    import csv
    import io


    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["variant", "group", "change", "seeds", "condition", "episodes",
                *(f"{m}{s}" for _, m in TABLE_METRICS for s in ("", "_ci_lo", "_ci_hi")),
                "train_success_last_50", "train_length_last_50", "train_minutes"])
    for r in result["variants"]:
        for c in result["conditions"]:
            if c not in r["conditions"]:
                continue
            s = r["conditions"][c]
            w.writerow([r["variant"], r["group"], r["change"], " ".join(map(str, r["seeds"])), c, s["episodes"],
                        *(f"{v:.4f}" for _, m in TABLE_METRICS for v in (s[m], *s[f"{m}_ci95"])),
                        f"{r['train_success_last_50']:.4f}", f"{r['train_length_last_50']:.2f}",
                        f"{r['train_minutes']:.2f}"])
    return buf.getvalue()


def report_png(result: dict[str, Any], path: Path) -> None:
    """Validation success with 95% CIs: one row per variant, one marker per condition."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    rows, conds = result["variants"], result["conditions"]
    fig, ax = plt.subplots(figsize=(8.0, 1.6 + 0.38 * len(rows)))
    step = 0.6 / max(1, len(conds))
    for j, c in enumerate(conds):
        ys, xs, lo, hi = [], [], [], []
        for i, r in enumerate(rows):
            if c in r["conditions"]:
                s = r["conditions"][c]
                ys.append(i - 0.3 + step * (j + 0.5))
                xs.append(s["success_rate"])
                lo.append(s["success_rate"] - s["success_rate_ci95"][0])
                hi.append(s["success_rate_ci95"][1] - s["success_rate"])
        ax.errorbar(xs, ys, xerr=[lo, hi], fmt="o", ms=4, capsize=2, label=c)
    ax.set_yticks(range(len(rows)), [r["variant"] for r in rows])
    ax.invert_yaxis()
    ax.set_xlim(-0.02, 1.02)
    ax.set_xlabel(f"validation success rate (95% CI; {result['episodes']} episodes per run and condition)")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(f"DQN single-factor ablation ({result['training_episodes']} training episodes per run)", fontsize=10)
    fig.tight_layout()
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)
