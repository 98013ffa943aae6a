"""`ldvrl-bench evaluate`: greedy evaluation of trained runs, or of a baseline, on held-out seeds."""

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
    episodes: int = typer.Option(20, min=1, help="Episodes per (run or baseline, seed)."),
    seeds: str = typer.Option("0", help="Held-out evaluation seeds, e.g. 0,1,2 or 0-2."),
    env: str = typer.Option("uav", help="Env for baselines: uav, toy or a Gymnasium id (runs use their own)."),
    as_json: bool = typer.Option(False, "--json", help="Print the results as JSON."),
    out: Path | None = typer.Option(None, help="Also write the result record (with every episode) here."),
    n_boot: int = typer.Option(10_000, min=100, help="Bootstrap resamples for the 95% CIs."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Success rate, mean length and return, collisions, target losses, each with a 95% bootstrap CI."""
    from ldvrl_bench.agents.evaluation import METRICS
    from ldvrl_bench.agents.evaluation import evaluate as run_eval
    from ldvrl_runtime.provenance import result_record, write_json_atomic

    seed_list = parse_seeds(seeds)
    total = (len(run) + (1 if policy else 0)) * episodes * len(seed_list)
    if total > ANNOUNCE_EPISODES:
        typer.echo(f"evaluate: running {total:,} episodes ({episodes} per source and seed, {len(seed_list)} "
                   f"seed(s)); Ctrl-C to stop", err=True)
    res = run_eval([str(r) for r in run], policy, episodes=episodes, seeds=seed_list, env=env,
                   n_boot=n_boot, progress=progress and not as_json)
    config: dict[str, Any] = {"runs": [str(r) for r in run], "policy": policy, "episodes": episodes, "seeds": seed_list,
              "env": env, "n_boot": n_boot}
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
