"""`ldvrl-bench study run|status|report|list`: studies declared as TOML specs (``ldvrl_bench/studies``)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from ldvrl_runtime.errors import interruptible

study_app = typer.Typer(no_args_is_help=True, help="Studies: trials x seeds, chosen on validation seeds, judged once "
                                                   "on a sealed test split, reported (serial or on Ray).")


def _spec_path(spec: str) -> Path:
    """A spec file, or the name of a shipped spec (``table2`` -> the package's specs/table2.toml)."""
    from ldvrl_bench.studies import SPECS_DIR

    p = Path(spec)
    if p.is_file():
        return p
    shipped = SPECS_DIR / f"{spec}.toml"
    if p.suffix == "" and shipped.is_file():
        return shipped
    names = sorted(f.stem for f in SPECS_DIR.glob("*.toml"))
    raise ValueError(f"study spec {spec!r} is neither a file nor a shipped spec: choose a .toml file or one of "
                     f"{names}")


@study_app.command("list")
def list_specs() -> None:
    """The shipped study specs, one line each: name, trials and what it measures."""
    from ldvrl_bench.studies import SPECS_DIR
    from ldvrl_bench.studies.spec import load_spec

    for f in sorted(SPECS_DIR.glob("*.toml")):
        s = load_spec(f)
        first = s.description.strip().splitlines()[0] if s.description.strip() else ""
        budgets = f" (budgets: {', '.join(sorted(s.budgets))})" if s.budgets else ""
        typer.echo(f"{s.name}: {len(s.trial_names())} trials{budgets}. {first}")


@study_app.command("run")
def run(
    spec: str = typer.Argument(..., help="A study spec (.toml) or the name of a shipped one (ldvrl-bench study list)."),
    out: Path | None = typer.Option(None, help="The study's folder [default: $LDVRL_CACHE_DIR/studies/NAME]."),
    budget: str | None = typer.Option(None, help="A budget the spec declares ([budgets.NAME], e.g. quick)."),
    executor: str = typer.Option("ray", help="ray (a local Ray instance, or --address) or serial (in this process)."),
    address: str | None = typer.Option(None, help="An existing Ray cluster (ray://HOST:PORT or HOST:PORT; default "
                                                  "$RAY_ADDRESS, else a local instance)."),
    cpus_per_trial: float = typer.Option(1.0, "--cpus-per-trial", help="CPUs Ray reserves for each trial."),
    retries: int = typer.Option(1, help="Times a failed trial is retried before it is reported as failed."),
    only: list[str] = typer.Option([], "--only", help="Run only this trial (repeatable)."),
    no_test: bool = typer.Option(False, "--no-test", help="Stop after the choice: do not read the test split."),
) -> None:
    """Run a study, or continue a killed one: finished trials are kept, a killed trial resumes from its
    checkpoint, failed ones are retried then reported; then the choice on validation seeds, the one read of
    the sealed test split, and the report."""
    from ldvrl_bench.studies.executor import RayExecutor, make_executor
    from ldvrl_bench.studies.report import write_report
    from ldvrl_bench.studies.spec import load_spec
    from ldvrl_bench.studies.store import Store, default_store
    from ldvrl_bench.studies.study import run_study

    path = _spec_path(spec)
    study = load_spec(path)
    ex = make_executor(executor, address=address, retries=retries, cpus=cpus_per_trial)
    where = out if out is not None else default_store(study.name)
    try:
        with interruptible():  # SIGINT / SIGTERM: finished trials are kept, one line, exit 130 / 143
            st = run_study(study, where, executor=ex, budget=budget, read_test_split=not no_test, only=only)
    finally:
        if isinstance(ex, RayExecutor):
            ex.shutdown()
    written = write_report(study.with_budget(budget), Store(where), str(where / "spec.toml"))
    c = st["counts"]
    typer.echo(f"study {study.name}: {c['done']} done, {c['failed']} failed, {c['pending']} pending -> {where}")
    typer.echo(f"report: {written[0]}")


def _spec_of(directory: Path):  # -> StudySpec
    from ldvrl_bench.studies.spec import parse_spec
    from ldvrl_bench.studies.store import Store

    rec = Store(directory).study()
    return parse_spec(rec["spec"], where=f"{directory}/study.json").with_budget(rec.get("budget")), rec


@study_app.command("status")
def status_cmd(
    directory: Path = typer.Argument(..., help="A study's folder (the --out of study run)."),
    as_json: bool = typer.Option(False, "--json", help="Print the status as JSON."),
) -> None:
    """Trials done, failed and pending; the choice; the test read; candidates judged per split."""
    from ldvrl_bench.studies.store import Store
    from ldvrl_bench.studies.study import status

    spec, _ = _spec_of(directory)
    st = status(spec, Store(directory))
    if as_json:
        typer.echo(json.dumps(st, indent=1, default=str))
        return
    c = st["counts"]
    typer.echo(f"study {st['name']} in {st['dir']}: {c['done']} done, {c['failed']} failed, {c['pending']} pending")
    for name, err in st["failures"].items():
        typer.echo(f"  failed: {name}: {err}")
    if st["choice"]:
        typer.echo(f"  chosen on {st['choice']['split']}: {st['choice']['chosen']}")
    looks = ", ".join(f"{s}: {d['candidates']} candidate{'s' if d['candidates'] != 1 else ''} judged, "
                      f"{d['reads']} read{'s' if d['reads'] != 1 else ''}" for s, d in st["looks"].items())
    typer.echo(f"  test splits: {looks or 'none read'}")


@study_app.command("report")
def report_cmd(
    directory: Path = typer.Argument(..., help="A study's folder (the --out of study run)."),
) -> None:
    """Write the study's report.md, report.html (self-contained), table.csv and figure.png from its store."""
    from ldvrl_bench.studies.report import write_report
    from ldvrl_bench.studies.store import Store

    spec, rec = _spec_of(directory)
    for p in write_report(spec, Store(directory), str(directory / "spec.toml")):
        typer.echo(f"wrote {p}")
