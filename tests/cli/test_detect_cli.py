"""`ldvrl-bench detect`: single runs, --json, --parity, --compare outputs, and bad input."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ldvrl_bench.bench.detect import (
    DetectConfig,
    Timing,
    compare_configs,
    compare_ratios,
    detect_record,
    run_compare,
    run_detect,
    run_detect_interleaved,
)
from ldvrl_bench.bench.frames_sample import save_sample, synthetic_sample
from ldvrl_bench.cli import app
from ldvrl_bench.yolo.cfgs import micro_cfg

runner = CliRunner()
DETECT = ["bench", "detect"]  # the command under test
FAST = ["--warmup", "1", "--min-runs", "3", "--min-time", "0", "--max-runs", "3"]


@pytest.fixture(scope="module")
def sample_path(tmp_path_factory):
    s = synthetic_sample(n=4, seed=0)
    p = tmp_path_factory.mktemp("sample") / "s.npz"
    return save_sample(p, depth_m=s.depth_m, rgb=s.rgb, seg=s.seg, boxes=s.boxes, target_ids=s.target_ids,
                       meta=s.meta)


@pytest.fixture(scope="module")
def micro_cfgs(tmp_path_factory):
    d = tmp_path_factory.mktemp("cfgs")
    out = {}
    for kind, ch in (("depth", 1), ("rgb", 3)):
        p = d / f"micro-{kind}.cfg"
        p.write_text(micro_cfg(128, 96, channels=ch, classes=1))
        out[kind] = p
    return out


def test_seg_json_has_the_promised_fields(sample_path):
    res = runner.invoke(app, [*DETECT, "--method", "seg", "--sample", str(sample_path), "--json", *FAST])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    for key in ("p50_ms", "p90_ms", "p99_ms", "mean_ms", "n", "method", "input", "size", "backend", "threads",
                "versions", "cpu_model", "machine", "config", "seed", "results"):
        assert key in data, key
    assert data["n"] == 3 and len(data["results"]["samples_ms"]) == 3
    assert data["method"] == "seg" and data["input"] == "segmentation"
    assert data["results"]["detected_frames"] == 4
    assert data["p50_ms"] <= data["p90_ms"] <= data["p99_ms"]


@pytest.mark.parametrize("backend", ["opencv", "ort"])
def test_yolo_with_a_given_cfg_runs_on_both_backends(tmp_path, sample_path, micro_cfgs, backend):
    out = tmp_path / "r.json"
    res = runner.invoke(app, [*DETECT, "--method", "yolov4-tiny", "--input", "rgb", "--cfg", str(micro_cfgs["rgb"]),
                              "--backend", backend, "--threads", "1", "--sample", str(sample_path), "--out",
                              str(out), *FAST])
    assert res.exit_code == 0, res.output
    assert f"yolov4-tiny/rgb/{backend}/128x96/t1" in res.output
    rec = json.loads(out.read_text())
    assert rec["threads"] == 1 and rec["backend"] == backend
    assert rec["results"]["detector"]["backend"] == backend
    assert rec["results"]["detector"]["trained"] is False


def test_parity_flag_reports_agreement(tmp_path, sample_path, micro_cfgs):
    res = runner.invoke(app, [*DETECT, "--parity", "--method", "yolov4", "--input", "depth", "--cfg",
                              str(micro_cfgs["depth"]), "--sample", str(sample_path), "--threads", "1"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.output)
    assert rep["frames"] == 4 and rep["max_box_diff_px"] <= 1.0 and rep["count_mismatches"] == 0


@pytest.mark.parametrize("args, message", [
    (["--method", "yolov4-tiny", "--size", "128x72"], "not a multiple of 32"),
    (["--method", "yolo9"], "method must be one of"),
    (["--method", "yolov4", "--backend", "tensorrt"], "backend must be one of"),
    (["--method", "yolov4", "--input", "segmentation"], "input must be one of ('depth', 'rgb'), got 'segmentation'"),
    (["--method", "yolov4", "--weights", "w.weights"], "--weights needs --cfg"),
    (["--method", "seg", "--sample", "nowhere.npz"], "ldvrl-bench dataset record"),
    (["--compare"], "--compare needs --out"),
])
def test_bad_input_is_a_clear_error(args, message):
    res = runner.invoke(app, [*DETECT, *args])
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output


def test_missing_weights_name_the_init_command(tmp_path, sample_path, micro_cfgs):
    res = runner.invoke(app, [*DETECT, "--method", "yolov4-tiny", "--cfg", str(micro_cfgs["rgb"]), "--input", "rgb",
                              "--weights", str(tmp_path / "none.weights"), "--backend", "opencv", "--sample",
                              str(sample_path), *FAST])
    assert res.exit_code == 2 and "ldvrl-bench weights init --cfg" in res.output


def test_run_detect_cycles_frames_and_keeps_every_sample(sample_path, micro_cfgs, tmp_path):
    cfg = DetectConfig(method="yolov4-tiny", input_kind="depth", cfg=str(micro_cfgs["depth"]), threads=1,
                       sample=str(sample_path))
    row = run_detect(cfg, Timing(warmup=1, min_runs=9, min_time_s=0, max_runs=9), generated_dir=tmp_path)
    assert row["n"] == 9 and len(row["samples_ms"]) == 9 and row["timed_frames"] == 4 and row["frames"] == 4
    assert row["detector"]["intra_op_threads"] == 1 and row["detector"]["size"] == "128x96"
    rec = detect_record(cfg, row)
    assert rec["kind"] == "detect" and rec["seed"] == 0 and rec["config"]["threads"] == 1


def test_compare_writes_tables_charts_and_ratios(tmp_path, sample_path, micro_cfgs):
    over = {"yolov4-tiny": str(micro_cfgs["rgb"]), "yolov4:rgb": str(micro_cfgs["rgb"]),
            "yolov4:depth": str(micro_cfgs["depth"])}
    out = tmp_path / "cmp"
    rec = run_compare(out, threads=1, timing=Timing(warmup=1, min_runs=2, min_time_s=0, max_runs=2),
                      sizes=[(128, 96), (256, 160)], sample=str(sample_path), cfg_overrides=over,
                      generated_dir=tmp_path / "gen")
    rows = rec["results"]["rows"]
    figures = [r["figure"] for r in rows]
    assert figures.count("fig13") == 5 and figures.count("fig14") == 4
    assert figures.count("size_sweep") == 2 * 2 * 2
    # backends x {1 thread} + ORT without layout optimisation + OpenCV without Winograd
    assert figures.count("tiny_backends") == 4
    for name in ("compare.json", "summary.md", "samples.csv", "fig13.csv", "fig13.md", "fig14.csv",
                 "size_sweep.csv", "tiny_backends.csv"):
        assert (out / name).is_file(), name
    for png in ("fig13.png", "fig14.png", "size_sweep.png", "tiny_backends.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(out / "fig14.csv") as fh:
        f14 = list(csv.DictReader(fh))
    assert {(r["backend"], r["input"]) for r in f14} == {(b, i) for b in ("opencv", "ort") for i in ("depth", "rgb")}
    with open(out / "samples.csv") as fh:
        assert sum(1 for _ in fh) == 1 + sum(r["n"] for r in rows)  # every timed call is there
    saved = json.loads((out / "compare.json").read_text())
    assert saved["kind"] == "detect-compare" and "machine" in saved and "versions" in saved
    ratios = rec["results"]["ratios"]
    seg = next(r for r in rows if r["method"] == "seg")["p50_ms"]
    tiny_ort = next(r for r in rows if r["figure"] == "fig13" and r["method"] == "yolov4-tiny"
                    and r["backend"] == "ort")["p50_ms"]
    assert ratios["tiny_over_seg_ort"] == pytest.approx(tiny_ort / seg)
    assert "## Ratios" in (out / "summary.md").read_text()


def test_compare_configs_cover_the_papers_figures():
    rows = compare_configs(threads=2)
    f13 = [c for f, c in rows if f == "fig13"]
    assert [c.method for c in f13] == ["seg", "yolov4-tiny", "yolov4-tiny", "yolov4", "yolov4"]
    f14 = [c for f, c in rows if f == "fig14"]
    assert {(c.method, c.input_kind) for c in f14} == {("yolov4", "depth"), ("yolov4", "rgb")}
    sweep = {c.size for f, c in rows if f == "size_sweep"}
    assert sweep == {(128, 96), (256, 160), (416, 416)}
    labels = [c.label for f, c in rows if f == "tiny_backends"]
    assert len(labels) == len(set(labels)) == 7  # 2 backends x {1, 2} threads + 3 explanatory variants
    assert any(lb.endswith("/opt-extended") for lb in labels) and any(lb.endswith("/spin") for lb in labels)


def test_compare_ratios_from_rows():
    rows = [{"figure": "fig13", "method": "seg", "backend": "numpy", "p50_ms": 0.01},
            {"figure": "fig13", "method": "yolov4-tiny", "backend": "ort", "p50_ms": 4.0},
            {"figure": "fig14", "method": "yolov4", "backend": "ort", "input": "depth", "p50_ms": 40.0},
            {"figure": "fig14", "method": "yolov4", "backend": "ort", "input": "rgb", "p50_ms": 50.0},
            {"figure": "tiny_backends", "backend": "ort", "p50_ms": 4.0},
            {"figure": "tiny_backends", "backend": "opencv", "p50_ms": 10.0}]
    r = compare_ratios(rows)
    assert r["tiny_over_seg_ort"] == pytest.approx(400.0)
    assert r["yolov4_rgb_over_depth_ort"] == pytest.approx(1.25)
    assert r["ort_over_best_tiny"] == pytest.approx(1.0)
    assert r["tiny_over_seg_opencv"] is None


def test_synthetic_sample_is_seeded():
    a, b = synthetic_sample(5, seed=3), synthetic_sample(5, seed=3)
    np.testing.assert_array_equal(a.seg, b.seg)
    assert not np.array_equal(a.seg, synthetic_sample(5, seed=4).seg)


def test_interleaved_rounds_pool_samples_per_config(sample_path, micro_cfgs, tmp_path):
    cfgs = [DetectConfig(method="yolov4", input_kind=k, cfg=str(micro_cfgs[k]), threads=1, sample=str(sample_path))
            for k in ("depth", "rgb")]
    rows = run_detect_interleaved(cfgs, Timing(warmup=1, min_runs=6, min_time_s=0, max_runs=6), rounds=3,
                                  generated_dir=tmp_path)
    assert [r["input"] for r in rows] == ["depth", "rgb"]
    for r in rows:
        assert r["rounds"] == 3 and r["n"] == 6 and len(r["samples_ms"]) == 6
    with pytest.raises(ValueError, match="rounds"):
        run_detect_interleaved(cfgs, rounds=0)


def test_out_never_replaces_a_users_file_without_force(tmp_path, sample_path):
    mine = tmp_path / "mine.json"
    mine.write_text("mine")
    res = runner.invoke(app, [*DETECT, "--method", "seg", "--sample", str(sample_path), "--out", str(mine), *FAST])
    assert res.exit_code == 2 and f"--out {mine} exists; pass --force" in res.output and mine.read_text() == "mine"
    res = runner.invoke(app, [*DETECT, "--method", "seg", "--sample", str(sample_path), "--out", str(mine), "--force",
                              *FAST])
    assert res.exit_code == 0 and json.loads(mine.read_text())["method"] == "seg"
    res = runner.invoke(app, [*DETECT, "--compare", "--out", str(tmp_path)])  # holds mine.json
    assert res.exit_code == 2 and "already holds files; pass --force" in res.output
    res = runner.invoke(app, [*DETECT, "--compare", "--out", str(mine)])
    assert res.exit_code == 2 and "is a file; name a folder" in res.output


@pytest.mark.parametrize(("args", "message"), [
    (["--graph-opt", "max"], "error: graph optimisation must be one of ['all', 'basic', 'disable', 'extended'], "
                             "got 'max'"),
    (["--conf", "2"], "error: confidence threshold must be in [0, 1], got 2.0"),
    (["--cfg", "nosuch.cfg"], "error: --cfg: YOLO-only option(s), but --method seg reads the segmentation mask "
                              "(use --method yolov4-tiny or yolov4)"),
])
def test_seg_refuses_settings_it_would_ignore(args, message):
    res = runner.invoke(app, [*DETECT, "--method", "seg", *args])
    assert res.exit_code == 2
    assert res.output.strip() == message
