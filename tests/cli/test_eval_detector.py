"""`ldvrl-bench eval-detector`: .onnx and .weights through the registry, the JSON record, one-line refusals."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from cli_output import one_line_error
from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_bench.data.detect import DetectDatasetConfig, build_detect_dataset
from ldvrl_bench.yolo.cfgs import micro_cfg
from ldvrl_bench.yolo.files import export_onnx_file, init_weights_file
from ldvrl_runtime.detectors.model_files import sha256_file

runner = CliRunner()


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """A 6-frame simulator dataset (rgb + depth) and micro YOLOs: 1-class rgb (.weights + .onnx), 1-class depth
    (.onnx), 80-class rgb (.weights)."""
    d = tmp_path_factory.mktemp("evaldet")
    out = {"data": d / "ds"}
    build_detect_dataset(DetectDatasetConfig(n=6, seed=1, worlds=3, servo_fraction=0, dqn_fraction=0), out["data"])
    for name, channels, classes in (("rgb1", 3, 1), ("depth1", 1, 1), ("rgb80", 3, 80)):
        cfg = d / f"{name}.cfg"
        cfg.write_text(micro_cfg(128, 96, channels=channels, classes=classes))
        w = init_weights_file(cfg, 2, d / f"{name}.weights")
        out[f"{name}.cfg"], out[f"{name}.weights"] = cfg, w
        out[f"{name}.onnx"] = export_onnx_file(cfg, w, d / f"{name}.onnx", dynamic_size=True)
    return out


def run(*args: str | Path):
    return runner.invoke(app, ["eval-detector", *[str(a) for a in args], "--no-progress"])


def test_onnx_json_record(files):
    r = run("--weights", files["rgb1.onnx"], "--data", files["data"], "--json")
    assert r.exit_code == 0, r.output
    rec = json.loads(r.output)
    assert rec["split"] == "test" and rec["input"] == "rgb" and rec["backend"] == "ort"
    assert rec["n_images"] == 2  # 6 frames over 3 worlds, one world per split
    assert rec["weights_sha256"] == sha256_file(files["rgb1.onnx"])
    assert rec["dataset_manifest_sha256"] == sha256_file(files["data"] / "manifest.json")
    for key in ("map50", "map50_95"):
        assert 0.0 <= rec[key] <= 1.0 and rec[key] == rec["metrics"][key]
    assert rec["provenance"]["kind"] == "eval-detector" and "machine" in rec["provenance"]
    assert rec["provenance"]["config"]["conf_threshold"] == 0.001


def test_weights_with_its_sibling_cfg_and_the_text_line(files):
    r = run("--weights", files["rgb1.weights"], "--data", files["data"], "--split", "val")
    assert r.exit_code == 0, r.output
    assert r.output.startswith(f"rgb1.weights on {files['data']} val (rgb, 2 images, ")
    assert "mAP@0.5 " in r.output and "mAP@0.5:0.95 " in r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 2 and lines[1].startswith("  random_pose: 2 images, ")  # the one frame source here


def test_depth_model_reads_the_depth_images(files, tmp_path):
    out = tmp_path / "res.json"
    r = run("--weights", files["depth1.onnx"], "--data", files["data"], "--out", out)
    assert r.exit_code == 0, r.output
    assert json.loads(out.read_text())["input"] == "depth"
    # --out is never overwritten
    assert one_line_error(run("--weights", files["depth1.onnx"], "--data", files["data"], "--out", out)) == \
        f"error: --out {out} exists; pass --force to replace it"


def test_empty_and_malformed_datasets(files, tmp_path):
    (tmp_path / "empty").mkdir()
    msg = one_line_error(run("--weights", files["rgb1.onnx"], "--data", tmp_path / "empty"))
    assert msg == (f"error: --data {tmp_path / 'empty'} is not a detection dataset: it has no manifest.json "
                   "(make one with `ldvrl-bench dataset detect --out DIR`)")
    bad = tmp_path / "bad"
    shutil.copytree(files["data"], bad)
    (bad / "manifest.json").write_text("{oops")
    msg = one_line_error(run("--weights", files["rgb1.onnx"], "--data", bad))
    assert msg.startswith(f"error: {bad / 'manifest.json'} is not valid JSON (")


def test_a_label_outside_the_image(files, tmp_path):
    bad = tmp_path / "outside"
    shutil.copytree(files["data"], bad)
    ann = bad / "annotations" / "test.json"
    gt = json.loads(ann.read_text())
    gt["annotations"].append({"id": 99, "image_id": gt["images"][0]["id"], "category_id": 1,
                              "bbox": [120.0, 10.0, 9.0, 5.0], "area": 45.0, "iscrowd": 0})  # 120 + 9 = 129 > 128
    ann.write_text(json.dumps(gt))
    msg = one_line_error(run("--weights", files["rgb1.onnx"], "--data", bad))
    assert msg == (f"error: {ann}: annotation 99 box [x=120, y=10, w=9, h=5] lies outside its 128x72 image "
                   "(or is empty)")


def test_a_class_count_that_disagrees_with_the_cfg(files):
    msg = one_line_error(run("--weights", files["rgb80.weights"], "--data", files["data"]))
    assert msg == ("error: the model has 80 classes (its cfg) but the dataset has 1 (target): evaluate a "
                   "1-class model")


def test_weights_that_do_not_match_their_cfg(files):
    msg = one_line_error(run("--weights", files["rgb1.weights"], "--cfg", files["rgb80.cfg"], "--data",
                             files["data"]))
    size = files["rgb1.weights"].stat().st_size
    assert msg.startswith(f"error: {files['rgb1.weights']}: truncated darknet weights: {size} bytes, but "
                          f"{files['rgb80.cfg']} needs ")
    # the other way round: more bytes than the 1-class cfg needs
    msg = one_line_error(run("--weights", files["rgb80.weights"], "--cfg", files["rgb1.cfg"], "--data",
                             files["data"]))
    assert msg.startswith(f"error: {files['rgb80.weights']}: weights do not match {files['rgb1.cfg']}: the file has ")


def test_unknown_split(files):
    msg = one_line_error(run("--weights", files["rgb1.onnx"], "--data", files["data"], "--split", "dev"))
    assert msg == "error: unknown split 'dev'; choose from train, val, test"


@pytest.mark.parametrize("extra, expected", [
    (["--input", "depth"], "error: --input depth: {w} reads rgb frames (its input channels)"),
    (["--input", "seg"], "error: --input must be rgb or depth, got 'seg'"),
    (["--cfg", "x.cfg"], "error: --cfg goes with a .weights file; an .onnx model carries its cfg"),
    (["--size", "100x96"], None),
])
def test_option_refusals(files, extra, expected):
    msg = one_line_error(run("--weights", files["rgb1.onnx"], "--data", files["data"], *extra))
    if expected is not None:
        assert msg == expected.format(w=files["rgb1.onnx"])
    else:
        assert "100" in msg and "32" in msg  # the size rule's own message


def test_model_file_refusals(files, tmp_path):
    pt = tmp_path / "model.pt"
    pt.write_bytes(b"")
    assert one_line_error(run("--weights", pt, "--data", files["data"])) == \
        f"error: --weights {pt}: expected a darknet .weights or an .onnx file"
    missing = tmp_path / "none.onnx"
    assert one_line_error(run("--weights", missing, "--data", files["data"])) == \
        f"error: --weights {missing} does not exist"
    lone = tmp_path / "lone.weights"
    shutil.copy(files["rgb1.weights"], lone)
    assert one_line_error(run("--weights", lone, "--data", files["data"])) == \
        f"error: --weights {lone} needs its darknet cfg: {tmp_path / 'lone.cfg'} does not exist; pass --cfg"
