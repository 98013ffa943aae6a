"""`ldvrl-bench reproduce`: an item runs the command its report names, the report carries that command's numbers
beside the paper's claim, a finished item is kept on a rerun, and bad options are one line."""

import json

from cli_output import one_line_error
from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_bench.studies.reproduce import items

runner = CliRunner()


def test_every_budget_lists_the_papers_items_once():
    for budget in ("quick", "full"):
        names = [i.name for i in items(budget, "serial", None)]
        assert names == ["fig12", "fig1", "fig13-14", "success", "yolo-loop", "table2", "fig8-11", "input-encoder"]
    quick = {i.name: i for i in items("quick", "serial", None)}
    assert ("study", "run", "table2", "--out", "{dir}", "--executor", "serial", "--budget", "quick") == \
        quick["table2"].commands[0]
    full = {i.name: i for i in items("full", "ray", "127.0.0.1:6390")}
    assert full["table2"].commands[0] == ("study", "run", "table2", "--out", "{dir}", "--executor", "ray",
                                          "--address", "127.0.0.1:6390")


def test_an_item_reports_its_commands_numbers_and_is_kept_on_a_rerun(tmp_path):
    out = tmp_path / "repro"
    res = runner.invoke(app, ["reproduce", "--out", str(out), "--only", "fig12", "--executor", "serial"])
    assert res.exit_code == 0, res.output
    rows = json.loads((out / "items" / "fig12" / "models.json").read_text())["results"]
    md = (out / "report.md").read_text()
    for r in rows:  # the numbers the models command wrote, as the report states them
        assert f"{r['algo'].upper()}: {r['total_parameters']:,} parameters over {len(r['networks'])} network(s)" in md
    assert "- **Command**: `ldvrl-bench models --json`" in md and "**Paper**: DQN has the fewest parameters" in md
    assert "## Fig. 1: one decision per pipeline (`fig1`)" in md and "not run yet" in md
    assert "<h1>Reproduction of Nguyen et al. (2023), section 5</h1>" in (out / "report.html").read_text()
    stamp = (out / "items" / "fig12" / "item.json").stat().st_mtime_ns
    res = runner.invoke(app, ["reproduce", "--out", str(out), "--only", "fig12", "--executor", "serial"])
    assert res.exit_code == 0 and "fig12: done before, kept" in res.output
    assert (out / "items" / "fig12" / "item.json").stat().st_mtime_ns == stamp
    line = one_line_error(runner.invoke(app, ["reproduce", "--out", str(out), "--budget", "full", "--only", "fig12"]))
    assert "holds a reproduction at --budget quick" in line


def test_bad_reproduce_options_are_one_line(tmp_path):
    assert "--budget 'huge'" in one_line_error(runner.invoke(app, ["reproduce", "--out", str(tmp_path / "r"),
                                                                   "--budget", "huge"]))
    assert "--only 'fig99' is not an item" in one_line_error(runner.invoke(app, [
        "reproduce", "--out", str(tmp_path / "r"), "--only", "fig99"]))
    assert "--executor 'mpi'" in one_line_error(runner.invoke(app, ["reproduce", "--out", str(tmp_path / "r"),
                                                                    "--executor", "mpi"]))
