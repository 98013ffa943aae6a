"""Pooling the suite's cells of runs that are seeds of one setting (``runs.rundir.run_setting``): one
row per setting and condition with the seeds' episodes together, and every seed's own success beside it.

:func:`pool_seeds` pools the seeds one ``evaluate --suite`` flies itself; :func:`pool_records` pools cells
that live in several ``suite.json`` records (``ldvrl-bench suite pool``), e.g. a third seed trained after
the first two were flown and their run folders are gone. It refuses records flown under other rules
(suite, split, seeds, episodes per cell, ``--env-set`` or condition definitions differ), a run found in two
records or in none, and a run that lacks a condition: then the pooled figures would not be the same
experiment. The setting of each group is the user's word (the runs' folders may be gone, so their configs
cannot be read): name only seeds of one setting.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ldvrl_bench.evaluation.evaluate import format_ci, summarize
from ldvrl_bench.runs.model_files import load_torch_file
from ldvrl_bench.runs.rundir import distinct_labels, run_setting
from ldvrl_runtime.provenance import read_json_key


def _setting_of(run: str) -> tuple[str, str] | None:
    """(key, label) of a run's setting (``training.run_setting``), from its ``config.json``, or for a model
    file (a snapshot, a shipped ``.pt``) from the configs saved in it; None if it has neither."""
    path = Path(run)
    if (path / "config.json").is_file():
        return run_setting(read_json_key(path / "config.json", "config", "run config"))
    if path.suffix == ".pt" and path.is_file():
        rec = load_torch_file(path)
        saved = rec if isinstance(rec, dict) else {}
        if isinstance(saved.get("run_config"), dict) and isinstance(saved.get("agent_config"), dict):
            return run_setting({"run": rec["run_config"], "agent": rec["agent_config"], "env": rec.get("env_config")})
    return None


def pool_seeds(cells: list[dict[str, Any]], settings: dict[str, tuple[str, str]],
               n_boot: int = 10_000) -> list[dict[str, Any]]:
    """Per condition, the cells of runs that are seeds of one setting (two or more runs with one
    ``run_setting`` key), their episodes pooled.

    The CI resamples the pooled episodes, so it does not hold the spread between seeds; each row keeps
    every run's own success rate beside it (``per_run_success``) to show that spread.

    Args:
        cells: the suite's cells ({"policy", "condition", "summary", "episodes"}).
        settings: policy label -> (setting key, setting label), for the runs that have one.
        n_boot: bootstrap resamples.

    Returns:
        [{"setting", "runs", "condition", "summary", "per_run_success"}], settings in first-seen order.
    """
    members: dict[str, list[str]] = {}
    for policy, (key, _) in settings.items():
        members.setdefault(key, []).append(policy)
    groups = {k: runs for k, runs in members.items() if len(runs) > 1}
    label_of = dict(zip(groups, distinct_labels([(k, settings[runs[0]][1]) for k, runs in groups.items()]),
                        strict=True))
    rows = []
    for key, runs in groups.items():
        conds = list(dict.fromkeys(c["condition"] for c in cells if c["policy"] in runs))
        for cond in conds:
            mine = [c for r in runs for c in cells if c["policy"] == r and c["condition"] == cond]
            if len(mine) < len(runs):  # a seed not flown in this condition: no pooled figure for it
                continue
            rows.append({"setting": label_of[key], "runs": runs, "condition": cond,
                         "summary": summarize([e for c in mine for e in c["episodes"]], n_boot=n_boot),
                         "per_run_success": [c["summary"]["success_rate"] for c in mine]})
    return rows


#: What must be equal between records for their cells to be pooled.
POOL_RULES = ("suite", "split", "seeds", "episodes", "env_overrides", "conditions")


def parse_setting(text: str) -> tuple[str, list[str]]:
    """``"LABEL=run1,run2"`` -> (label, [run1, run2])."""
    label, sep, runs = text.partition("=")
    names = [r.strip() for r in runs.split(",") if r.strip()]
    if not sep or not label.strip() or len(names) < 2:
        raise ValueError(f"--setting {text!r}: write LABEL=RUN,RUN[,...] (two or more runs of one setting)")
    if len(set(names)) != len(names):
        raise ValueError(f"--setting {text!r} names a run twice")
    return label.strip(), names


def pool_records(records: list[dict[str, Any]], settings: list[tuple[str, list[str]]],
                 n_boot: int = 10_000) -> dict[str, Any]:
    """Per setting and condition: the named runs' cells from ``records`` (suite.json ``results``), pooled.

    Raises:
        ValueError: records flown under other rules, or a run that is missing, doubled or lacks a condition.
    """
    if not records or not settings:
        raise ValueError("give at least one --record and one --setting")
    first = records[0]
    for k, rec in enumerate(records[1:], start=2):
        for rule in POOL_RULES:
            if rec.get(rule) != first.get(rule):
                raise ValueError(f"record {k} was flown with another {rule} ({rec.get(rule)!r}) than record 1 "
                                 f"({first.get(rule)!r}): its cells are not the same experiment")
    conditions = [c["name"] for c in first["conditions"]]
    named = [run for _, runs in settings for run in runs]
    twice = sorted({run for run in named if named.count(run) > 1})
    if twice:
        raise ValueError(f"run(s) {twice} named in two --setting groups: a run is a seed of one setting")
    for _, runs in settings:
        for run in runs:
            holders = [k for k, rec in enumerate(records, start=1) if run in rec["policies"]]
            if len(holders) != 1:
                raise ValueError(f"run {run!r} is in {'no record' if not holders else f'records {holders}'}: "
                                 f"name each run of a setting in exactly one --record")
            have = {c["condition"] for rec in records for c in rec["cells"] if c["policy"] == run}
            missing = [c for c in conditions if c not in have]
            if missing:
                raise ValueError(f"run {run!r} has no {missing[0]!r} cell: fly it in every condition first")
    # the suite's own pooling, fed the user's grouping (the setting key is the label: the configs may be gone)
    cells = [c for rec in records for c in rec["cells"]]
    rows = pool_seeds(cells, {run: (label, label) for label, runs in settings for run in runs}, n_boot)
    return {"rules": {r: first.get(r) for r in POOL_RULES if r != "conditions"}, "conditions": conditions,
            "pooled": rows}


def pooled_markdown(result: dict[str, Any]) -> str:
    """Conditions as rows, settings as columns: pooled success [95% CI] (each run's own rate); the suite's table."""
    rules = result["rules"]
    lines = [f"Suite `{rules['suite']}`, {rules['split']} seeds {rules['seeds']}, {rules['episodes']} episodes per "
             "run and condition, seeds pooled across records: success rate [95% bootstrap CI over the pooled "
             "episodes] (each run's own rate).", "", *pooled_table(result["pooled"], result["conditions"])]
    return "\n".join(lines) + "\n"


def pooled_table(pooled: list[dict[str, Any]], conditions: Sequence[str]) -> list[str]:
    """The Markdown lines of :func:`pool_seeds` rows: conditions as rows, settings as columns, pooled success
    [95% CI] and each run's own rate in parentheses ("-" where a setting has no row for a condition)."""
    settings = list(dict.fromkeys(p["setting"] for p in pooled))
    pby = {(p["setting"], p["condition"]): p for p in pooled}
    lines = ["| condition | " + " | ".join(f"{s} ({len(next(p for p in pooled if p['setting'] == s)['runs'])} "
                                         "runs)" for s in settings) + " |",
             "|---|" + "---|" * len(settings)]
    for n in conditions:
        cells = []
        for st in settings:
            p = pby.get((st, n))
            cells.append("-" if p is None else format_ci(p["summary"], "success_rate", 2) + " ("
                         + ", ".join(f"{v:.2f}" for v in p["per_run_success"]) + ")")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return lines
