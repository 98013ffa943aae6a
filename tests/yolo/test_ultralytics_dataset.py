"""The Ultralytics path's pieces that need no Ultralytics: the dataset mirror + yaml, the config, the CLI's refusals.

These run in the main venv (torch 2.13.0, no Ultralytics); the training itself is
``tests/yolo/test_ultralytics_train.py`` (the ultralytics extra's own venv).
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_bench.yolo.ultralytics_train import (
    INSTALL_COMMAND,
    UltralyticsTrainConfig,
    check_run_folder,
    ship_ultralytics,
    write_dataset_mirror,
)

sys.path.insert(0, str(Path(__file__).parent))
from cli_output import one_line_error  # noqa: E402  (tests/ is on sys.path via conftest)
from tiny_dataset import write_tiny_dataset  # noqa: E402

runner = CliRunner()
DETECT = ["bench", "detect"]  # the command under test
HAS_ULTRALYTICS = importlib.util.find_spec("ultralytics") is not None


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("tiny") / "data", {"train": 6, "val": 3, "test": 2})


def test_the_mirror_links_every_file_of_the_same_split_and_the_yaml_points_at_it(tiny, tmp_path):
    run = tmp_path / "run"
    yaml_path = write_dataset_mirror(UltralyticsTrainConfig(data=str(tiny)), run)
    mirror = (run / "dataset").resolve()
    # stems are numbered across splits in the tiny dataset: train 000000-000005, val 000006-000008, test 9-10
    expect = {"train": range(0, 6), "val": range(6, 9), "test": range(9, 11)}
    for split, stems in expect.items():
        images = sorted(p.name for p in (run / "dataset" / "images" / split).iterdir())
        assert images == [f"{i:06d}.png" for i in stems]
        for i in stems:
            img, lab = (run / "dataset" / "images" / split / f"{i:06d}.png",
                        run / "dataset" / "labels" / split / f"{i:06d}.txt")
            assert img.is_symlink() and os.readlink(img) == str(tiny.resolve() / "rgb" / "images" / split / img.name)
            assert lab.is_symlink() and lab.read_text() == (tiny / "rgb" / "labels" / split / lab.name).read_text()
    text = yaml_path.read_text()
    assert text.splitlines()[1:] == [f'path: "{mirror}"', "train: images/train", "val: images/val",
                                     "test: images/test", "names:", '  0: "target"']
    assert not list(tiny.rglob("*.cache"))  # nothing is written into the dataset itself


def test_train_limit_keeps_the_first_frames_and_counts_are_checked(tiny, tmp_path):
    run = tmp_path / "run"
    write_dataset_mirror(UltralyticsTrainConfig(data=str(tiny), train_limit=2), run)
    assert sorted(p.name for p in (run / "dataset" / "images" / "train").iterdir()) == ["000000.png", "000001.png"]
    assert len(list((run / "dataset" / "images" / "val").iterdir())) == 3  # val and test stay whole
    # a manifest that promises more frames than the folder holds: a half-copied dataset
    bad = write_tiny_dataset(tmp_path / "bad", {"train": 2, "val": 1, "test": 1})
    manifest = json.loads((bad / "manifest.json").read_text())
    manifest["n_images"]["val"] = 5
    (bad / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"split val has 1 images, its manifest says 5$"):
        write_dataset_mirror(UltralyticsTrainConfig(data=str(bad)), tmp_path / "run2")
    (bad / "rgb" / "labels" / "train" / "000000.txt").unlink()
    manifest["n_images"]["val"] = 1
    (bad / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"image 000000\.png of split train has no label rgb/labels/train/000000\.txt"):
        write_dataset_mirror(UltralyticsTrainConfig(data=str(bad)), tmp_path / "run3")


def test_config_refusals_name_the_bad_value():
    with pytest.raises(ValueError, match=r"^--arch 'yolov5n': the Ultralytics path trains yolo11n or yolov8n$"):
        UltralyticsTrainConfig(data="d", arch="yolov5n")
    with pytest.raises(ValueError, match=r"^--input 'depth': the Ultralytics path trains on rgb frames only"):
        UltralyticsTrainConfig(data="d", input_kind="depth")
    with pytest.raises(ValueError, match=r"^imgsz must be a multiple of 32 \(>= 32\), got 100$"):
        UltralyticsTrainConfig(data="d", imgsz=100)
    assert UltralyticsTrainConfig.from_dict({"data": "d", "epochs": 2}) == UltralyticsTrainConfig(data="d", epochs=2)


def test_run_folder_rules(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("a user's file")
    with pytest.raises(ValueError, match=r"full already exists; pass --resume"):
        check_run_folder(tmp_path / "full", resume=False)
    with pytest.raises(ValueError, match=r"not an Ultralytics detector run \(no config\.json and "
                                         r"ultralytics/weights/last\.pt\)"):
        check_run_folder(tmp_path / "full", resume=True)
    check_run_folder(tmp_path / "new", resume=False)  # a fresh folder is fine


def test_ship_refuses_what_is_no_finished_ultralytics_run(tmp_path):
    with pytest.raises(ValueError, match=r"is not a finished Ultralytics detector run"):
        ship_ultralytics(tmp_path, "yolo11n-target-rgb", tmp_path / "w")
    with pytest.raises(ValueError, match=r"--name must be a plain file stem"):
        ship_ultralytics(tmp_path, "a/b", tmp_path / "w")


def test_cli_unknown_arch_is_one_line(tiny, tmp_path):
    res = runner.invoke(app, ["train-detector", "--data", str(tiny), "--out", str(tmp_path / "r"), "--arch", "yolo9"])
    assert one_line_error(res) == "error: --arch 'yolo9': choose yolov4-tiny, yolo11n, yolov8n"
    assert not (tmp_path / "r").exists()


@pytest.mark.skipif(HAS_ULTRALYTICS, reason="ultralytics is importable here: the missing-extra message cannot show")
def test_cli_without_the_extra_names_it_and_the_readme_command(tiny, tmp_path):
    res = runner.invoke(app, ["train-detector", "--data", str(tiny), "--out", str(tmp_path / "r"), "--arch", "yolo11n"])
    assert res.exit_code == 1, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert lines == [f"error: --arch yolo11n / yolov8n needs the ultralytics extra (ultralytics is not importable "
                     f"here), in a venv of its own: {INSTALL_COMMAND}"]
    assert not (tmp_path / "r").exists()  # refused before anything was written


def test_eval_detector_scores_an_ultralytics_export_told_by_its_metadata(tmp_path):
    import numpy as np
    from ultralytics_onnx import META, constant_model

    data = write_tiny_dataset(tmp_path / "one", {"train": 1, "val": 1, "test": 1})
    (ann,) = json.loads((data / "annotations" / "test.json").read_text())["annotations"]  # frame 0 has a target
    x, y, w, h = ann["bbox"]
    # a constant output whose one box IS the ground truth: centre (x + w/2, y + h/2 + 12) in the 128x96 network
    # (12 rows of letterbox padding on top), so both mAPs are exactly 1 - if it is decoded as an Ultralytics head
    model = constant_model(tmp_path / "m.onnx", np.array([[[x + w / 2], [y + h / 2 + 12], [w], [h], [0.9]]]), META)
    res = runner.invoke(app, ["eval-detector", "--weights", str(model), "--data", str(data), "--json", "--no-progress"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output)
    # 1.0 up to COCOeval's float sum of 101 interpolated precisions
    assert (rec["map50"], rec["map50_95"]) == (pytest.approx(1.0, abs=1e-12), pytest.approx(1.0, abs=1e-12))
    assert (rec["n_targets"], rec["backend"]) == (1, "ort")


def test_detect_times_an_ultralytics_export_and_refuses_depth(tmp_path):
    import numpy as np
    from ultralytics_onnx import META, constant_model

    model = constant_model(tmp_path / "m.onnx", np.array([[[64.0], [48.0], [20.0], [10.0], [0.9]]]), META)
    res = runner.invoke(app, [*DETECT, "--method", "yolo11n", "--input", "rgb", "--onnx", str(model), "--threads", "1",
                              "--warmup", "1", "--min-runs", "3", "--min-time", "0", "--max-runs", "3", "--json"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output)["results"]
    assert (rec["label"], rec["n"], rec["detector"]["family"]) == ("yolo11n/rgb/ort/128x96/t1", 3, "ultralytics")
    assert rec["detected_frames"] == rec["frames"]  # the constant box is inside every frame
    bad = runner.invoke(app, [*DETECT, "--method", "yolo11n", "--backend", "opencv", "--input", "rgb"])
    assert one_line_error(bad) == ("error: --backend opencv: --method yolo11n runs an Ultralytics ONNX on ort and "
                                   "reads rgb frames (pass --input rgb; --onnx FILE for another export)")


def test_weights_verify_knows_the_shipped_yolo11n():
    root = Path(__file__).resolve().parents[2] / "weights"
    shipped = root / "yolo11n-target-rgb.onnx"
    if not shipped.is_file():
        pytest.skip("no shipped yolo11n-target-rgb.onnx in this checkout")
    res = runner.invoke(app, ["weights", "verify", str(shipped)])
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    listed = json.loads((root / "manifest.json").read_text())["files"][shipped.name]["sha256"]
    assert (info["kind"], info["arch"], info["trained"], info["classes"], info["sha256"]) == \
        ("ultralytics-onnx", "yolo11n", True, 1, listed)
