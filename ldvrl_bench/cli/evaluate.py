"""`ldvrl-bench evaluate`: greedy evaluation of trained runs, or of a baseline, on held-out seeds; ``--suite``
flies them through the generalisation suite's conditions (``agents/suite.py``, docs/generalisation.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from ldvrl_runtime.seeds import parse_seeds

#: Requests with more episodes than this in total say how many they will run before starting.
ANNOUNCE_EPISODES = 1_000


def evaluate(
    run: list[Path] = typer.Option([], "--run", help="Run dir with a model.pt, or a .pt model file (repeatable)."),
    policy: str | None = typer.Option(None, help="Evaluate a baseline instead: random or servo."),
    episodes: int | None = typer.Option(None, min=1, help="Episodes per (run or baseline, seed) [default 20; "
                                         "with --suite, the suite's, e.g. 50]."),
    seeds: str = typer.Option("0", help="Held-out evaluation seeds, e.g. 0,1,2 or 0-2."),
    env: str = typer.Option("uav", help="Env for baselines: uav, toy or a Gymnasium id (runs use their own)."),
    as_json: bool = typer.Option(False, "--json", help="Print the results as JSON."),
    out: Path | None = typer.Option(None, help="Also write the result record (with every episode) here; with "
                                     "--suite, a folder for suite.md/.csv/.png/.json (rerun to resume)."),
    env_set: list[str] = typer.Option([], "--env-set", help="Env config field, KEY=VALUE (repeatable), set on top "
                                      "of each run's own env config and of the baseline's."),
    suite: str | None = typer.Option(None, help="Fly a named suite of conditions: generalisation or smoke."),
    split: str = typer.Option("test", help="With --suite: the seed set, test (report) or validation (select)."),
    n_boot: int = typer.Option(10_000, min=100, help="Bootstrap resamples for the 95% CIs."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Success rate, mean length and return, collisions, target losses, each with a 95% bootstrap CI."""
    from ldvrl_bench.agents.evaluation import METRICS
    from ldvrl_bench.agents.evaluation import evaluate as run_eval
    from ldvrl_bench.cli.train import parse_assignments
    from ldvrl_runtime.provenance import result_record, write_json_atomic

    overrides = parse_assignments(env_set, "--env-set")
    if suite is not None:
        _run_suite(suite, run, policy, episodes, seeds, split, env, overrides, out, n_boot, as_json)
        return
    if split != "test":
        raise ValueError("--split only applies with --suite")
    episodes = episodes or 20
    seed_list = parse_seeds(seeds)
    total = (len(run) + (1 if policy else 0)) * episodes * len(seed_list)
    if total > ANNOUNCE_EPISODES:
        typer.echo(f"evaluate: running {total:,} episodes ({episodes} per source and seed, {len(seed_list)} "
                   f"seed(s)); Ctrl-C to stop", err=True)
    res = run_eval([str(r) for r in run], policy, episodes=episodes, seeds=seed_list, env=env,
                   n_boot=n_boot, progress=progress and not as_json, env_overrides=overrides)
    config: dict[str, Any] = {"runs": [str(r) for r in run], "policy": policy, "episodes": episodes, "seeds": seed_list,
              "env": env, "n_boot": n_boot, "env_overrides": overrides}
    record = result_record("evaluate", res, config=config, seed=seed_list[0])
    if out is not None:
        write_json_atomic(out, record)
    if as_json:
        flat = {**res["pooled"], "per_source": res["per_source"], "config": config,
                "machine": record["machine"], "versions": record["versions"]}
        typer.echo(json.dumps(flat, indent=2))
        return
    pooled = res["pooled"]
    t = Table(title=f"evaluation: {', '.join(config['runs']) or policy} ({pooled['episodes']} episodes)")
    t.add_column("metric")
    t.add_column("mean", justify="right")
    t.add_column("95% CI", justify="right")
    for m in METRICS:
        lo, hi = pooled[f"{m}_ci95"]
        t.add_row(m, f"{pooled[m]:.3f}", f"[{lo:.3f}, {hi:.3f}]")
    Console().print(t)
    if len(res["per_source"]) > 1:
        ts = Table(title="per run")
        for col in ("source", "success_rate", "mean_length", "mean_return"):
            ts.add_column(col)
        for s in res["per_source"]:
            ts.add_row(s["source"], *(f"{s['summary'][k]:.3f}" for k in ("success_rate", "mean_length",
                                                                          "mean_return")))
        Console().print(ts)


def _run_suite(suite: str, run: list[Path], policy: str | None, episodes: int | None, seeds: str, split: str,
               env: str, overrides: dict[str, Any], out: Path | None, n_boot: int, as_json: bool) -> None:
    """``evaluate --suite``: every run and the baseline in every condition; the table, CSV and heat map."""
    from ldvrl_bench.agents.evaluation import POLICIES, apply_env_overrides, model_file_of
    from ldvrl_bench.agents.suite import SEED_SETS, run_suite, suite_conditions, suite_markdown, write_report
    from ldvrl_runtime.provenance import result_record

    conditions, default_episodes = suite_conditions(suite)
    if seeds != "0":
        raise ValueError(f"--seeds does not apply with --suite: its seeds are the --split sets {SEED_SETS}")
    if split not in SEED_SETS:
        raise ValueError(f"--split must be one of {sorted(SEED_SETS)}, got {split!r}")
    if policy is not None and policy not in POLICIES:
        raise ValueError(f"--policy must be one of {POLICIES}, got {policy!r}")
    for r in run:
        model_file_of(r)  # a missing model fails now, not after an hour of other cells
    apply_env_overrides(env, {}, overrides)
    if out is not None:
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out} is a file: with --suite it names a folder for the suite's files")
        if out.is_dir() and any(out.iterdir()) and not (out / "cells").is_dir():
            raise ValueError(f"--out {out} is a non-empty folder that holds no suite cells: choose a new folder")
    n_ep = episodes or default_episodes
    n_cells = (len(run) + (1 if policy else 0)) * len(conditions)
    typer.echo(f"evaluate --suite {suite}: {n_cells} cells x {n_ep} episodes ({split} seeds "
               f"{list(SEED_SETS[split])}); Ctrl-C to stop{', rerun to resume' if out else ''}", err=True)
    res = run_suite(suite, runs=[str(r) for r in run], policies=[policy] if policy else [], episodes=n_ep,
                    split=split, env=env, env_overrides=overrides, n_boot=n_boot,
                    out_dir=out, log=None)
    config: dict[str, Any] = {"suite": suite, "runs": [str(r) for r in run], "policy": policy, "episodes": n_ep,
                              "split": split, "seeds": list(SEED_SETS[split]), "env": env,
                              "env_overrides": overrides, "n_boot": n_boot}
    record = result_record("evaluate-suite", res, config=config, seed=SEED_SETS[split][0])
    if out is not None:
        for p in write_report(res, out, record):
            typer.echo(f"wrote {p}", err=True)
    if as_json:
        typer.echo(json.dumps({"config": config, "cells": [{k: c[k] for k in ("policy", "condition", "summary")}
                                                           for c in res["cells"]]}, indent=2))
    else:
        typer.echo(suite_markdown(res))
