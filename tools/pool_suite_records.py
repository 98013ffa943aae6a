"""Pool the seeds of one setting across suite records flown at different times, e.g. a third seed trained after
the first two were flown and their run folders are gone.

    python tools/pool_suite_records.py --record A/suite.json --record B/suite.json \
        --setting "DQN (tuned, lstm, depth)=runs/cmp/dqn-lstm-s0,runs/cmp/dqn-lstm-s1,runs/cmp/dqn-lstm-s2" \
        [--setting ...] --out DIR

``evaluate --suite`` pools the seeds it flies itself; this pools cells that live in several ``suite.json``
records. It refuses records flown under other rules (suite, split, seeds, episodes per cell, ``--env-set``
or condition definitions differ), a run found in two records or in none, and a run that lacks a condition:
then the pooled figures would not be the same experiment. The setting of each group is the user's word
(the runs' folders may be gone, so their configs cannot be read): name only seeds of one setting. Writes
DIR/pooled.md (per condition and setting: pooled success [95% bootstrap CI over episodes] and each run's own
rate) and DIR/pooled.json (the result envelope with every input record's sha256).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path
from typing import Any

from ldvrl_bench.agents.suite import pool_seeds, pooled_table
from ldvrl_runtime.fileio import write_json_atomic, write_text_atomic
from ldvrl_runtime.provenance import read_json_key, result_record

#: What must be equal between records for their cells to be pooled.
RULES = ("suite", "split", "seeds", "episodes", "env_overrides", "conditions")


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
        for rule in RULES:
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
    return {"rules": {r: first.get(r) for r in RULES if r != "conditions"}, "conditions": conditions,
            "pooled": rows}


def pooled_markdown(result: dict[str, Any]) -> str:
    """Conditions as rows, settings as columns: pooled success [95% CI] (each run's own rate); the suite's table."""
    rules = result["rules"]
    lines = [f"Suite `{rules['suite']}`, {rules['split']} seeds {rules['seeds']}, {rules['episodes']} episodes per "
             "run and condition, seeds pooled across records: success rate [95% bootstrap CI over the pooled "
             "episodes] (each run's own rate).", "", *pooled_table(result["pooled"], result["conditions"])]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--record", action="append", required=True, type=Path, help="a suite.json (repeatable)")
    ap.add_argument("--setting", action="append", required=True, help="LABEL=RUN,RUN[,...] (repeatable)")
    ap.add_argument("--out", required=True, type=Path, help="output folder (must not hold pooled.* yet)")
    ap.add_argument("--n-boot", type=int, default=10_000, help="bootstrap resamples (default 10000)")
    args = ap.parse_args(argv)
    try:
        records = [read_json_key(p, "results", "suite record") for p in args.record]
        for p, rec in zip(args.record, records, strict=True):
            if not isinstance(rec, dict) or not all(k in rec for k in ("cells", "policies", "conditions")):
                raise ValueError(f"{p} is not a suite record (no cells, policies or conditions)")
        settings = [parse_setting(s) for s in args.setting]
        targets = [args.out / "pooled.md", args.out / "pooled.json"]
        if any(t.exists() for t in targets):
            raise ValueError(f"{args.out} already holds pooled.md/pooled.json: choose another --out")
        result = pool_records(records, settings, n_boot=args.n_boot)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    inputs = [{"path": str(p), "sha256": hashlib.sha256(p.read_bytes()).hexdigest()} for p in args.record]
    write_text_atomic(targets[0], pooled_markdown(result))
    write_json_atomic(targets[1], result_record("suite-pooled", result, config={
        "records": inputs, "settings": [{"label": lab, "runs": runs} for lab, runs in settings],
        "n_boot": args.n_boot}))
    print(pooled_markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
