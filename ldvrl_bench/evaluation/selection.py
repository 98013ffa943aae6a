"""Choose a run's model on validation seeds: the snapshot-choice rule (``ldvrl-bench suite choose``).

    ldvrl-bench suite choose --record VAL/suite.json [--record VAL2/suite.json ...] [--out choice.json]

Each record is an ``evaluate --suite ... --split validation --run SNAPSHOT ...`` (or ``validation2``,
``validation3``, ...) result; several records add conditions to the same snapshots (a condition flown later) or other
snapshots (another seed's run, to choose between runs), and are refused unless they were flown on the same split,
seeds and episodes per cell with the same ``--env-set``; every snapshot must have every condition. The rule: the
highest mean success over the conditions, ties broken by the highest lowest success, then by the highest mean
return. Prints one row per snapshot (mean, lowest, mean return, each condition's success) and the chosen one;
``--out`` writes the same as JSON. Test-split records are refused: choosing on the test seeds would tune on them
(docs/generalisation.md, "Seeds").
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from ldvrl_bench.evaluation.suite import VALIDATION_SPLITS
from ldvrl_runtime.provenance import read_json_key, result_record

#: What must be equal between records for their conditions to be read side by side.
RULES = ("suite", "split", "seeds", "episodes", "env_overrides")


def score_table(records: list[dict[str, Any]]) -> tuple[list[str], list[dict[str, Any]]]:
    """The conditions and one row per policy (its success per condition, mean, lowest, mean return), best first.

    Raises:
        ValueError: no record or no cell, a test-split record, records flown under other rules, a cell (policy and
            condition) in two records, or a policy that lacks a condition.
    """
    if not records:
        raise ValueError("give at least one --record")
    for k, rec in enumerate(records, start=1):
        if rec.get("split") not in VALIDATION_SPLITS:
            raise ValueError(f"record {k} was flown on the {rec.get('split')!r} split: choose on validation seeds "
                             f"only, {list(VALIDATION_SPLITS)} (choosing on the test seeds would tune on them)")
        for rule in RULES:
            if rec.get(rule) != records[0].get(rule):
                raise ValueError(f"record {k} was flown with another {rule} ({rec.get(rule)!r}) than record 1 "
                                 f"({records[0].get(rule)!r}): its cells are not the same experiment")
    success: dict[str, dict[str, float]] = {}
    returns: dict[str, dict[str, float]] = {}
    conditions: list[str] = []
    for k, rec in enumerate(records, start=1):
        conditions += [c["name"] for c in rec["conditions"] if c["name"] not in conditions]
        for cell in rec["cells"]:
            policy, cond = cell["policy"], cell["condition"]
            if cond in success.get(policy, {}):
                raise ValueError(f"{policy} on {cond!r} is in record {k} and an earlier one: give each cell once")
            success.setdefault(policy, {})[cond] = float(cell["summary"]["success_rate"])
            returns.setdefault(policy, {})[cond] = float(cell["summary"]["mean_return"])
    if not success:
        raise ValueError("the records hold no cells: fly some snapshots first")
    rows: list[dict[str, Any]] = []
    for policy, by_cond in success.items():
        missing = [c for c in conditions if c not in by_cond]
        if missing:
            raise ValueError(f"{policy} lacks condition(s) {missing}: fly every snapshot on every condition")
        rates = [by_cond[c] for c in conditions]
        rows.append({"policy": policy, "success": {c: by_cond[c] for c in conditions},
                     "mean": sum(rates) / len(rates), "lowest": min(rates),
                     "mean_return": sum(returns[policy][c] for c in conditions) / len(conditions)})
    # rounded: means of k/n rates summed in another order differ in the last bit, and that is a tie
    rows.sort(key=lambda r: (round(r["mean"], 9), round(r["lowest"], 9), r["mean_return"]), reverse=True)
    return conditions, rows


def markdown(conditions: list[str], rows: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table, best first, the chosen one in bold."""
    lines = ["| snapshot | mean | lowest | mean return | " + " | ".join(conditions) + " |",
             "|---" * (4 + len(conditions)) + "|"]
    for k, r in enumerate(rows):
        name = f"**{r['policy']}** (chosen)" if k == 0 else r["policy"]
        cells = " | ".join(f"{r['success'][c]:.2f}" for c in conditions)
        lines.append(f"| {name} | {r['mean']:.3f} | {r['lowest']:.2f} | {r['mean_return']:.1f} | {cells} |")
    return "\n".join(lines) + "\n"


def read_suite_records(paths: list[Path], need: tuple[str, ...]) -> list[dict[str, Any]]:
    """The ``results`` of each ``suite.json`` in ``paths``; ValueError naming a file that is not a suite record
    (it lacks one of ``need``)."""
    for p in paths:
        if not p.is_file():
            raise ValueError(f"suite record {p} does not exist: give the suite.json of an evaluate --suite --out DIR")
    records = [read_json_key(p, "results", "suite record") for p in paths]
    for p, rec in zip(paths, records, strict=True):
        if not isinstance(rec, dict) or not all(k in rec for k in need):
            raise ValueError(f"{p} is not a suite record (no {', '.join(need[:-1])} or {need[-1]})")
    return records


def inputs_of(paths: list[Path]) -> list[dict[str, str]]:
    """Each input record's path and sha256, for the provenance of what was made from them."""
    return [{"path": str(p), "sha256": hashlib.sha256(p.read_bytes()).hexdigest()} for p in paths]


def choice_record(paths: list[Path], conditions: list[str], rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The result envelope of a choice: the table, the chosen snapshot, the rule and every input's sha256."""
    return result_record("snapshot-choice", {"conditions": conditions, "rows": rows, "chosen": rows[0]["policy"]},
                         config={"records": inputs_of(paths),
                                 "rule": "highest mean success, then highest lowest, then mean return"})
