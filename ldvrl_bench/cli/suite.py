"""`ldvrl-bench suite choose|pool`: the product rules read off suite records (``evaluate --suite`` results).

``choose``: the validation snapshot-choice rule (:mod:`ldvrl_bench.evaluation.selection`); ``pool``: the
seeds of one setting pooled across records flown at different times (:mod:`ldvrl_bench.evaluation.pooling`).
"""

from __future__ import annotations

from pathlib import Path

import typer

suite_app = typer.Typer(no_args_is_help=True, help="Suite records: choose a model on validation seeds, pool the "
                                                   "seeds of one setting across records.")


@suite_app.command("choose")
def choose(
    record: list[Path] = typer.Option(..., "--record", help="A validation suite.json (repeat to add conditions "
                                                             "or snapshots)."),
    out: Path | None = typer.Option(None, help="Write the table and the choice as JSON here (a new file, or --force)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file."),
) -> None:
    """Choose a run's model on validation seeds: the highest mean success over the conditions, ties broken by
    the highest lowest success, then by the highest mean return.

    Records must be flown on the same split, seeds and episodes per cell with the same --env-set, and every
    snapshot must have every condition. Test-split records are refused: choosing on the test seeds would tune
    on them (docs/generalisation.md, "Seeds").
    """
    from ldvrl_bench.evaluation.selection import choice_record, markdown, read_suite_records, score_table
    from ldvrl_runtime.fileio import check_outputs, write_json_atomic

    check_outputs([("--out", out, "file")], force=force)
    records = read_suite_records(record, ("cells", "conditions", "split"))
    conditions, rows = score_table(records)
    if out is not None:
        write_json_atomic(out, choice_record(record, conditions, rows))
    typer.echo(markdown(conditions, rows), nl=False)
    typer.echo(f"chosen: {rows[0]['policy']}")


@suite_app.command("pool")
def pool(
    record: list[Path] = typer.Option(..., "--record", help="A suite.json (repeatable)."),
    setting: list[str] = typer.Option(..., "--setting", help="LABEL=RUN,RUN[,...]: two or more runs that are "
                                                             "seeds of one setting (repeatable)."),
    out: Path = typer.Option(..., help="Output folder (must not hold pooled.md / pooled.json yet, or --force)."),
    n_boot: int = typer.Option(10_000, "--n-boot", min=100, max=1_000_000, help="Bootstrap resamples."),
    force: bool = typer.Option(False, "--force", help="Replace pooled.md / pooled.json in --out (its other files "
                                                      "are kept)."),
) -> None:
    """Pool the seeds of one setting across suite records flown at different times (e.g. a third seed trained
    after the first two were flown and their run folders are gone).

    Writes OUT/pooled.md (per condition and setting: pooled success [95% bootstrap CI over episodes] and each
    run's own rate) and OUT/pooled.json (the result envelope with every input record's sha256).
    """
    from ldvrl_bench.evaluation.pooling import parse_setting, pool_records, pooled_markdown
    from ldvrl_bench.evaluation.selection import inputs_of, read_suite_records
    from ldvrl_runtime.fileio import check_outputs, write_json_atomic, write_text_atomic
    from ldvrl_runtime.provenance import result_record

    targets = [out / "pooled.md", out / "pooled.json"]
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; name a folder")
    check_outputs([("--out", t, "file") for t in targets], force=force)
    records = read_suite_records(record, ("cells", "policies", "conditions"))
    settings = [parse_setting(s) for s in setting]
    result = pool_records(records, settings, n_boot=n_boot)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(targets[0], pooled_markdown(result))
    write_json_atomic(targets[1], result_record("suite-pooled", result, config={
        "records": inputs_of(record), "settings": [{"label": lab, "runs": runs} for lab, runs in settings],
        "n_boot": n_boot}))
    typer.echo(pooled_markdown(result))
