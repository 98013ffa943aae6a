"""`ldvrl-bench dataset record|info` and the sample file format."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ldvrl_bench.bench.frames_sample import default_sample, load_sample, save_sample, synthetic_sample
from ldvrl_bench.cli import app
from ldvrl_runtime.frames import DEFAULT_MAX_DEPTH_M

runner = CliRunner()


def test_record_same_seed_same_bytes_and_info(tmp_path):
    out = tmp_path / "s.npz"
    digests = []
    for force in ([], ["--force"]):
        res = runner.invoke(app, ["dataset", "record", "--out", str(out), "--frames", "6", "--seed", "3", *force])
        assert res.exit_code == 0, res.output
        digests.append(out.read_bytes())
    assert digests[0] == digests[1]
    s = load_sample(out)
    assert len(s) == 6 and s.depth_m.shape == (6, 72, 128) and s.rgb.shape == (6, 72, 128, 3)
    assert s.meta["seed"] == 3 and s.meta["policy"] == "servo"
    res = runner.invoke(app, ["dataset", "info", str(out)])
    assert res.exit_code == 0 and json.loads(res.output)["frames"] == 6


def test_record_refuses_to_replace_a_file_without_force(tmp_path):
    out = tmp_path / "mine.npz"
    out.write_bytes(b"the user's file")
    res = runner.invoke(app, ["dataset", "record", "--out", str(out), "--frames", "2"])
    assert res.exit_code == 2 and "exists; pass --force" in res.output
    assert out.read_bytes() == b"the user's file"


def test_record_rejects_bad_policy(tmp_path):
    res = runner.invoke(app, ["dataset", "record", "--out", str(tmp_path / "x.npz"), "--frames", "2",
                              "--policy", "greedy"])
    assert res.exit_code == 2 and "policy" in res.output


def test_roundtrip_quantises_depth_within_the_documented_error(tmp_path):
    s = synthetic_sample(3, seed=1)
    p = save_sample(tmp_path / "s.npz", depth_m=s.depth_m, rgb=s.rgb, seg=s.seg, boxes=s.boxes,
                    target_ids=s.target_ids, meta={})
    back = load_sample(p)
    assert np.abs(back.depth_m - np.clip(s.depth_m, 0, DEFAULT_MAX_DEPTH_M)).max() <= DEFAULT_MAX_DEPTH_M / 510 + 1e-6
    np.testing.assert_array_equal(back.seg, s.seg)
    np.testing.assert_array_equal(back.boxes, s.boxes)


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="ldvrl-bench dataset record"):
        load_sample(tmp_path / "none.npz")
    lfs = tmp_path / "lfs.npz"
    lfs.write_text("version https://git-lfs.github.com/spec/v1\n")
    with pytest.raises(ValueError, match="git-LFS"):
        load_sample(lfs)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match="not a detection sample"):
        load_sample(other)


def test_shipped_sample_is_small_and_complete():
    assert default_sample().stat().st_size < 3_000_000
    s = load_sample()
    assert len(s) >= 64 and s.visible.mean() > 0.5
    assert s.meta["command"].startswith("ldvrl-bench dataset record")


def test_info_on_a_file_that_is_no_npz_says_so_and_suggests_no_overwrite(tmp_path):
    bad = tmp_path / "x.npz"
    bad.write_text("not an archive")
    res = runner.invoke(app, ["dataset", "info", str(bad)])
    assert res.exit_code == 2
    line = res.output.strip()
    assert line.startswith(f"error: {bad} is not an .npz archive (a frame sample is one)")
    assert "pickle" not in line and "--force" not in line and f"--out {tmp_path / 'sample.npz'}" in line
    assert bad.read_text() == "not an archive"
