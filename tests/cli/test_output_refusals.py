"""Commands that write results never replace a user's files without --force (refused before any work)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from ldvrl_bench.cli import app

runner = CliRunner()


@pytest.mark.parametrize("argv", [["bench", "env", "--steps", "1"], ["bench", "replay", "--capacity", "1"]])
def test_bench_out_file_is_not_replaced(tmp_path, argv):
    mine = tmp_path / "mine.json"
    mine.write_text("mine")
    res = runner.invoke(app, [*argv, "--out", str(mine)])
    assert res.exit_code == 2
    assert res.output.strip() == f"error: --out {mine} exists; pass --force to replace it"
    assert mine.read_text() == "mine"


@pytest.mark.parametrize("argv", [["bench", "pipeline", "--pipelines", "proposed"], ["bench", "quantize"],
                                  ["plot", "runs/none-*"]])
def test_out_folder_with_files_is_not_written_into(tmp_path, argv):
    full = tmp_path / "full"
    full.mkdir()
    (full / "mine.txt").write_text("mine")
    res = runner.invoke(app, [*argv, "--out", str(full)])
    assert res.exit_code == 2
    assert res.output.strip() == f"error: --out {full} already holds files; pass --force to write into it"
    assert sorted(p.name for p in full.iterdir()) == ["mine.txt"]
