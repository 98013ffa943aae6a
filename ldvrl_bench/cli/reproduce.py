"""`ldvrl-bench reproduce`: the paper's section 5 as one resumable job (``ldvrl_bench/studies/reproduce.py``)."""

from __future__ import annotations

from pathlib import Path

import typer


def reproduce(
    out: Path = typer.Option(..., "--out", help="The reproduction's folder (items/, report.md, report.html)."),
    budget: str = typer.Option("quick", help="quick (shipped weights, brief timings, one-seed studies: minutes) or "
                                             "full (the real reproduction: hours on 2 cores)."),
    executor: str = typer.Option("ray", help="Where the studies' trials run: ray (local instance or --address) or "
                                             "serial."),
    address: str | None = typer.Option(None, help="An existing Ray cluster for the studies (default $RAY_ADDRESS, "
                                                  "else a local instance)."),
    only: list[str] = typer.Option([], "--only", help="Run only this item (repeatable): fig12, fig1, fig13-14, "
                                                      "success, yolo-loop, table2, fig8-11, input-encoder."),
) -> None:
    """Remake the paper's section 5: Figs. 1, 8-14 and Table 2, plus success rates against the baselines and the
    YOLO framework in the loop, each beside the paper's number or claim; writes OUT/report.md and a
    self-contained OUT/report.html. Rerun the same command to continue a killed reproduction."""
    from ldvrl_bench.studies.executor import EXECUTORS
    from ldvrl_bench.studies.reproduce import reproduce as run

    if executor not in EXECUTORS:
        raise ValueError(f"--executor {executor!r}: choose one of {', '.join(EXECUTORS)}")
    if address is not None and executor != "ray":
        raise ValueError("--address names a Ray cluster: give it with --executor ray")
    report = run(out, budget=budget, executor=executor, address=address, only=tuple(only))
    typer.echo(f"report: {report} and {report.with_suffix('.html')}")
