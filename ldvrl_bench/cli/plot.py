"""`ldvrl-bench plot`: the paper's Figs. 8-11 from training runs."""

from __future__ import annotations

import glob
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from ldvrl_runtime.fileio import check_new_folder


def expand_runs(patterns: list[str]) -> tuple[list[Path], list[str]]:
    """Run directories named by ``patterns`` (paths or glob patterns the shell left unexpanded, such as
    ``runs/ddpg-s*`` when no DDPG run exists); returns (runs, the patterns that matched nothing)."""
    runs: list[Path] = []
    unmatched: list[str] = []
    for pat in patterns:
        if Path(pat).exists():
            found = [pat]
        else:
            found = sorted(glob.glob(pat)) if glob.has_magic(pat) else []
        if not found:
            unmatched.append(pat)
        runs += [Path(f) for f in found if Path(f) not in runs]
    return runs, unmatched


def plot(
    runs: list[str] = typer.Argument(..., help="Training run directories or glob patterns (seeds of one setting "
                                               "are averaged); patterns that match nothing are reported and skipped."),
    out: Path = typer.Option(..., "--out", help="Output directory for the PNGs and tables, e.g. out/figs."),
    window: int = typer.Option(10, min=1, help="Moving-average window in episodes."),
    success_steps: int | None = typer.Option(50, help="Reference line at this episode length (0 = none)."),
    force: bool = typer.Option(False, "--force", help="Write into an --out folder that already holds files."),
) -> None:
    """Average episode length and return per epoch, mean and 95% band over seeds (Figs. 8-11)."""
    from ldvrl_bench.evaluation.plots import plot_runs

    check_new_folder(out, force=force)
    dirs, unmatched = expand_runs(runs)
    if not dirs:
        raise ValueError(f"no training runs: nothing matched {', '.join(unmatched)}")
    for pat in unmatched:
        typer.echo(f"plot: {pat} matched no run directory; skipped", err=True)
    res = plot_runs(list(dirs), out, window=window, success_steps=success_steps or None)
    t = Table(title=f"training curves -> {out}")
    cols = list(res["groups"][0])
    for c in cols:
        t.add_column(c)
    for row in res["groups"]:
        t.add_row(*(f"{v:.3g}" if isinstance(v, float) else str(v) for v in row.values()))
    Console().print(t)
    for f in res["figures"]:
        typer.echo(f)
