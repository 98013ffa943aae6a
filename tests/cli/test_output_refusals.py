"""Commands that write results never replace a user's files without --force (refused before any work)."""

from __future__ import annotations

import json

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


def test_darknet_detector_never_replaces_a_weights_file_or_its_sidecar_without_force(tmp_path):
    from ldvrl_runtime.paths import shipped_file

    onnx = shipped_file("yolov4-tiny-target-rgb.onnx")
    out = tmp_path / "mine.weights"
    side = tmp_path / "mine.weights.manifest.json"
    out.write_bytes(b"my weights")
    res = runner.invoke(app, ["darknet-detector", "--onnx", str(onnx), "--out", str(out)])
    assert (res.exit_code, res.output.strip()) == (2, f"error: --out {out} exists; pass --force to replace it")
    out.unlink()
    side.write_text("my notes")  # the sidecar alone is the user's file too
    res = runner.invoke(app, ["detector", "darknet", "--onnx", str(onnx), "--out", str(out)])
    assert (res.exit_code, res.output.strip()) == (2, f"error: --out's sidecar {side} exists; pass --force to "
                                                      f"replace it")
    assert side.read_text() == "my notes" and not out.exists()
    out.write_bytes(b"my weights")
    res = runner.invoke(app, ["darknet-detector", "--onnx", str(onnx), "--out", str(out), "--force"])
    assert res.exit_code == 0, res.output
    assert out.read_bytes() != b"my weights" and json.loads(side.read_text())["file"] == "mine.weights"


@pytest.mark.parametrize("argv", [["bench", "update", "--what", "checkpoint"],
                                  ["detector", "eval", "--weights", "none.onnx", "--data", "none"],
                                  ["eval-detector", "--weights", "none.onnx", "--data", "none"]])
def test_an_existing_result_file_is_refused_before_the_work_and_force_gets_past_the_rule(tmp_path, argv):
    mine = tmp_path / "mine.json"
    mine.write_text("mine")
    res = runner.invoke(app, [*argv, "--out", str(mine)])
    assert (res.exit_code, res.output.strip()) == (2, f"error: --out {mine} exists; pass --force to replace it")
    assert mine.read_text() == "mine"
    if argv[0] != "bench":  # (bench update would time for real) the next check is the missing model file
        res = runner.invoke(app, [*argv, "--out", str(mine), "--force"])
        assert res.exit_code == 2 and "none.onnx" in res.output and "--force" not in res.output
