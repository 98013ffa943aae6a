"""`ldvrl-bench plot`: the paper's Figs. 8-11 from training runs."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table


def plot(
    runs: list[Path] = typer.Argument(..., help="Training run directories (seeds of one setting are averaged)."),
    out: Path = typer.Option(..., "--out", help="Output directory for the PNGs and tables."),
    window: int = typer.Option(10, min=1, help="Moving-average window in episodes."),
    success_steps: int | None = typer.Option(50, help="Reference line at this episode length (0 = none)."),
) -> None:
    """Average episode length and return per epoch, mean and 95% band over seeds (Figs. 8-11)."""
    from ldvrl_bench.agents.plotting import plot_runs

    try:
        res = plot_runs(list(runs), out, window=window, success_steps=success_steps or None)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    t = Table(title=f"training curves -> {out}")
    cols = list(res["groups"][0])
    for c in cols:
        t.add_column(c)
    for row in res["groups"]:
        t.add_row(*(f"{v:.3g}" if isinstance(v, float) else str(v) for v in row.values()))
    Console().print(t)
    for f in res["figures"]:
        typer.echo(f)
