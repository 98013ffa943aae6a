"""`ldvrl-bench train-detector`: a run on a tiny dataset, exact resume after a kill, and bad input."""

from __future__ import annotations

import csv
import json
import sys
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_bench.yolo.train import CHECKPOINT, DetectorTrainConfig, lr_at, train_detector

sys.path.insert(0, str(Path(__file__).parent))
from cli_output import one_line_error  # noqa: E402  (tests/ is on sys.path via conftest)
from tiny_dataset import write_tiny_dataset  # noqa: E402

runner = CliRunner()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("tiny") / "data", {"train": 16, "val": 4, "test": 4})


def _cfg(data: Path) -> DetectorTrainConfig:
    # 64x64 input (a 128x72 frame is resized to 64x36 and padded) keeps the test fast; 4 batches per epoch
    return DetectorTrainConfig(data=str(data), epochs=2, batch=4, width=64, height=64, checkpoint_every=2,
                               warmup_steps=2, tensorboard=False)


def test_run_writes_every_file_and_a_row_per_epoch(tiny, tmp_path):
    out = tmp_path / "run"
    summary = train_detector(_cfg(tiny), out)
    for name in ("config.json", "model.cfg", CHECKPOINT, "log.csv", "model.weights", "model.onnx", "summary.json",
                 "model.weights.manifest.json", "model.onnx.manifest.json"):
        assert (out / name).is_file(), name
    rows = list(csv.DictReader((out / "log.csv").open()))
    assert [r["epoch"] for r in rows] == ["0", "1"] and [r["step"] for r in rows] == ["4", "8"]
    assert summary["epochs"] == 2
    side = json.loads((out / "model.weights.manifest.json").read_text())
    assert side["trained"] is True and len(side["dataset_manifest_sha256"]) == 64
    assert "mask=0,1,2" in (out / "model.cfg").read_text()  # the trained masks: all six k-means anchors used


class Killed(Exception):
    pass


def test_killed_mid_epoch_then_resumed_gives_the_same_weights(tiny, tmp_path):
    cfg = _cfg(tiny)
    train_detector(cfg, tmp_path / "straight")

    def kill_at_7(step: int) -> None:
        if step == 7:  # epoch 1, batch 3 of 4: after the mid-epoch checkpoint of step 6, before the epoch's end
            raise Killed

    with pytest.raises(Killed):
        train_detector(cfg, tmp_path / "killed", on_step=kill_at_7)
    assert not (tmp_path / "killed" / "model.weights").exists()
    res = runner.invoke(app, ["train-detector", "--data", str(tiny), "--out", str(tmp_path / "killed"), "--resume",
                              "--no-progress"])
    assert res.exit_code == 0, res.output
    a = (tmp_path / "straight" / "model.weights").read_bytes()
    b = (tmp_path / "killed" / "model.weights").read_bytes()
    assert a == b  # bit-exact: the same batches, augmentations and steps were replayed
    strip = [{k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader((tmp_path / "straight" /
                                                                                      "log.csv").open())]
    again = [{k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader((tmp_path / "killed" /
                                                                                      "log.csv").open())]
    assert strip == again


def test_lr_schedule_by_hand():
    cfg = DetectorTrainConfig(lr=1.0, warmup_steps=4, lr_final_fraction=0.1)
    assert [lr_at(s, 14, cfg) for s in range(4)] == [0.25, 0.5, 0.75, 1.0]  # linear warm-up
    assert lr_at(4, 14, cfg) == pytest.approx(1.0)  # cosine starts at the peak
    assert lr_at(9, 14, cfg) == pytest.approx(0.1 + 0.9 * 0.5)  # half-way: (1 + cos(pi/2)) / 2
    assert lr_at(14, 14, cfg) == pytest.approx(0.1)


# ----------------------------------------------------------------- bad input, one line each

def _bad(args: list[str]) -> str:
    return one_line_error(runner.invoke(app, ["train-detector", "--no-progress", *args]))


def test_empty_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    line = _bad(["--data", str(tmp_path / "empty"), "--out", str(tmp_path / "run")])
    assert "is not a detection dataset: it has no manifest.json" in line
    assert not (tmp_path / "run").exists()


def test_malformed_manifest(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "manifest.json").write_text(json.dumps({"format": "something else"}))
    assert "format 'something else', expected 'ldvrl-detect-dataset v1'" in _bad(["--data", str(d), "--out",
                                                                                  str(tmp_path / "run")])
    (d / "manifest.json").write_text("{not json")
    assert "is not valid JSON" in _bad(["--data", str(d), "--out", str(tmp_path / "run")])


def _broken_label(tmp_path: Path, text: str) -> Path:
    d = write_tiny_dataset(tmp_path / "d", {"train": 4, "val": 4, "test": 1})
    (d / "rgb" / "labels" / "train" / "000002.txt").write_text(text)
    return d


def test_class_id_beyond_the_cfg(tmp_path):
    d = _broken_label(tmp_path, "1 0.5 0.5 0.1 0.1\n")
    line = _bad(["--data", str(d), "--out", str(tmp_path / "run")])
    assert "000002.txt:1: class id 1 is outside the cfg's 1 class(es) (valid: 0..0)" in line


def test_label_outside_the_image(tmp_path):
    d = _broken_label(tmp_path, "0 0.98 0.5 0.1 0.1\n")  # x2 = 0.98 + 0.05 = 1.03 > 1
    assert "000002.txt:1: box cx=0.98 cy=0.5 w=0.1 h=0.1 is not inside the image" in _bad(
        ["--data", str(d), "--out", str(tmp_path / "run")])


def test_malformed_label_line(tmp_path):
    d = _broken_label(tmp_path, "0 0.5 0.5 0.1\n")
    assert "000002.txt:1: expected 'class cx cy w h', got '0 0.5 0.5 0.1'" in _bad(
        ["--data", str(d), "--out", str(tmp_path / "run")])


def test_resume_of_a_folder_that_is_no_run(tiny, tmp_path):
    (tmp_path / "x").mkdir()
    line = _bad(["--data", str(tiny), "--out", str(tmp_path / "x"), "--resume"])
    assert f"--resume {tmp_path / 'x'}: not a detector training run" in line


def test_existing_run_is_not_overwritten(tiny, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    line = _bad(["--data", str(tiny), "--out", str(out)])
    assert f"--out {out} already exists; pass --resume" in line
    assert (out / "notes.txt").read_text() == "mine"


def test_bad_option_values(tiny, tmp_path):
    assert "--input must be one of ['depth', 'rgb'], got 'thermal'" in _bad(
        ["--data", str(tiny), "--out", str(tmp_path / "r"), "--input", "thermal"])
    assert "--precision must be one of ['bf16', 'fp32'], got 'fp8'" in _bad(
        ["--data", str(tiny), "--out", str(tmp_path / "r"), "--precision", "fp8"])


def test_config_round_trips_through_json(tiny):
    cfg = replace(_cfg(tiny), seed=3)
    assert DetectorTrainConfig.from_dict(json.loads(json.dumps(asdict(cfg)))) == cfg
    with pytest.raises(ValueError, match="bogus"):
        DetectorTrainConfig.from_dict({"bogus": 1})


def test_step_timing_runs_both_precisions():
    from ldvrl_bench.yolo.train import train_step_ms_per_image

    for precision in ("fp32", "bf16"):
        ms = train_step_ms_per_image("depth", precision, batch=2, repeats=1, width=64, height=64)
        assert ms > 0 and np.isfinite(ms)
