"""`ldvrl-bench ablation plan|run|report`: the single-factor DQN ablation (``agents/ablation.py``, docs/agents.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from ldvrl_bench.cli.options import plural

if TYPE_CHECKING:
    from ldvrl_bench.training.ablation import Plan

ablation_app = typer.Typer(no_args_is_help=True, help="The single-factor DQN ablation: plan, run (resumable), "
                                                      "report on the validation seeds.")

DEFAULT_OUT = Path("runs/ablation")


def _plan_from_options(out: Path, episodes: int | None, seeds: str | None, env: str | None, env_set: list[str],
                       agent_set: list[str]) -> Plan:
    """The plan the options ask for; with none given and a plan recorded in ``out``, that one."""
    from ldvrl_bench.training.ablation import DEFAULT_EPISODES, PLAN_FILE, make_plan, read_plan
    from ldvrl_runtime.seeds import parse_seeds

    if (out / PLAN_FILE).is_file() and episodes is None and seeds is None and env is None and not env_set \
            and not agent_set:
        return read_plan(out)
    return make_plan(out, episodes=episodes or DEFAULT_EPISODES, seeds=parse_seeds(seeds or "0"), env=env or "uav",
                     env_set=env_set, agent_set=agent_set)


_OUT = typer.Option(DEFAULT_OUT, "--out", help="The ablation's folder (one run folder per variant and seed).")
_EPISODES = typer.Option(None, min=1, help="Training episodes per run [default 250: see docs/agents.md].")
_SEEDS = typer.Option(None, help="Training seeds, e.g. 0 or 0-2 [default 0].")
_ENV = typer.Option(None, help="train --env: uav (default) or toy (a quick check of the tooling).")
_ENV_SET = typer.Option([], "--env-set", help="Env config field KEY=VALUE for every run (repeatable).")
_SET = typer.Option([], "--set", help="Agent config field KEY=VALUE for every run (repeatable), e.g. a smaller "
                                      "replay for a toy check; not a field the ablation varies.")


@ablation_app.command("plan")
def plan(out: Path = _OUT, episodes: int | None = _EPISODES, seeds: str | None = _SEEDS, env: str | None = _ENV,
         env_set: list[str] = _ENV_SET, agent_set: list[str] = _SET,
         as_json: bool = typer.Option(False, "--json", help="Print the plan as JSON.")) -> None:
    """List the ablation's runs (presets; each tuned change alone on paper; each removed from tuned; the new
    options on tuned) with their exact train commands. Writes nothing."""
    p = _plan_from_options(out, episodes, seeds, env, env_set, agent_set)
    if as_json:
        typer.echo(json.dumps(p.to_dict(), indent=2))
        return
    typer.echo(f"# {len(p.runs)} runs x {p.episodes} episodes (exploration schedule of the 400-episode presets), "
               f"seeds {list(p.seeds)}, into {out}")
    for r in p.runs:
        typer.echo(f"# {r.name}: {r.variant.group}: {r.variant.change}")
        typer.echo(r.command)


@ablation_app.command("run")
def run(out: Path = _OUT, episodes: int | None = _EPISODES, seeds: str | None = _SEEDS, env: str | None = _ENV,
        env_set: list[str] = _ENV_SET, agent_set: list[str] = _SET,
        only: list[str] = typer.Option([], "--only", help="Run only this run or variant (repeatable), e.g. tuned or "
                                                          "paper+loss-s0.")) -> None:
    """Train the plan's runs one at a time into --out; a rerun skips finished runs and resumes an interrupted one
    (with no plan options, it continues the plan recorded in --out)."""
    from ldvrl_bench.training.ablation import check_out, run_plan

    p = _plan_from_options(out, episodes, seeds, env, env_set, agent_set)
    check_out(out, p)
    for name in only:
        p.run_named(name)
    picked: list[str] = []
    for name in only:  # a variant name selects each of its seeds
        picked += [r.name for r in p.runs if name in (r.name, r.variant.name)]
    visited = run_plan(p, only=picked)
    done = sum(1 for v in visited if v["state"] == "done")
    typer.echo(f"ablation: {plural(len(visited), 'run')} visited ({done} finished before), plan in "
               f"{out / 'plan.json'}")


@ablation_app.command("report")
def report(directory: Path = typer.Argument(..., help="The ablation's folder (its plan.json and runs)."),
           out: Path | None = typer.Option(None, "--out", help="Report folder [default DIRECTORY/report]."),
           conditions: str | None = typer.Option(None, help="Suite conditions, comma-separated [default "
                                                            "as-trained,new-worlds,mirrored,speed-2.0]."),
           episodes: int | None = typer.Option(None, min=1, help="Validation episodes per run and condition "
                                                                 "[default 30]."),
           n_boot: int = typer.Option(10_000, min=100, help="Bootstrap resamples for the 95% CIs.")) -> None:
    """Fly every finished run on the validation seeds (suite seed 100) and write ablation.md/.csv/.png/.json."""
    from ldvrl_bench.training.ablation import REPORT_CONDITIONS, REPORT_EPISODES, report_markdown
    from ldvrl_bench.training.ablation import report as make_report

    if not directory.is_dir():
        raise ValueError(f"{directory} is not a folder: give the ablation's --out folder")
    conds: Any = REPORT_CONDITIONS if conditions is None else [c.strip() for c in conditions.split(",") if c.strip()]
    res = make_report(directory, out=out, conditions=conds, episodes=episodes or REPORT_EPISODES, n_boot=n_boot)
    typer.echo(report_markdown(res))
    typer.echo(f"wrote {(out or directory / 'report')}/ablation.md, .csv, .png, .json", err=True)
