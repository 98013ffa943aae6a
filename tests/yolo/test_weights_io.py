"""Darknet .weights writer/reader, seeded initialisation, sidecar manifests."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ldvrl_bench.yolo.cfgs import micro_cfg, yolov4_tiny_cfg
from ldvrl_bench.yolo.files import ensure_model, init_weights_file
from ldvrl_bench.yolo.weights_io import ConvParams, init_params, read_darknet_weights, write_darknet_weights
from ldvrl_runtime.detectors.darknet_cfg import DarknetCfg, check_weights_file, parse_weights_header
from ldvrl_runtime.detectors.model_files import sha256_file, sidecar_path


@pytest.fixture()
def micro_cfg_file(tmp_path):
    p = tmp_path / "micro.cfg"
    p.write_text(micro_cfg(64, 64, channels=3, classes=2))
    return p


def test_roundtrip_preserves_every_array_in_order(tmp_path, micro_cfg_file):
    cfg = DarknetCfg.from_file(micro_cfg_file)
    params = init_params(cfg, seed=3)
    path = write_darknet_weights(tmp_path / "w.weights", cfg, params, seen=12345)
    header, back = read_darknet_weights(path, cfg)
    assert (header.major, header.minor, header.revision, header.seen, header.nbytes) == (0, 2, 5, 12345, 20)
    assert len(back) == len(params) == len(cfg.convs)
    for a, b in zip(params, back, strict=True):
        for x, y in zip(a.arrays(), b.arrays(), strict=True):
            np.testing.assert_array_equal(x, y)
    assert path.stat().st_size == 20 + 4 * cfg.param_count


def test_file_layout_is_darknets(tmp_path, micro_cfg_file):
    """Byte-level check of the first layer: biases, BN scales, means, variances, then the kernel."""
    cfg = DarknetCfg.from_file(micro_cfg_file)
    params = init_params(cfg, seed=0)
    raw = write_darknet_weights(tmp_path / "w.weights", cfg, params).read_bytes()
    assert np.frombuffer(raw[:12], "<i4").tolist() == [0, 2, 5]
    floats = np.frombuffer(raw[20:], "<f4")
    first = params[0]
    f = cfg.convs[0].filters
    np.testing.assert_array_equal(floats[:f], first.biases)
    np.testing.assert_array_equal(floats[f:2 * f], first.bn_scales)
    np.testing.assert_array_equal(floats[2 * f:3 * f], first.bn_mean)
    np.testing.assert_array_equal(floats[3 * f:4 * f], first.bn_var)
    np.testing.assert_array_equal(floats[4 * f:4 * f + first.weights.size], first.weights.ravel())


def test_old_header_with_32bit_seen_is_read(tmp_path, micro_cfg_file):
    cfg = DarknetCfg.from_file(micro_cfg_file)
    path = write_darknet_weights(tmp_path / "old.weights", cfg, init_params(cfg, 0), version=(0, 1, 0), seen=7)
    header = check_weights_file(path, cfg)
    assert (header.nbytes, header.seen) == (16, 7)
    assert path.stat().st_size == 16 + 4 * cfg.param_count
    read_darknet_weights(path, cfg)


def test_header_parse_rejects_short_input():
    with pytest.raises(ValueError, match="truncated"):
        parse_weights_header(b"\x00" * 8)
    with pytest.raises(ValueError, match="header needs 20"):
        parse_weights_header(np.array([0, 2, 5], "<i4").tobytes() + b"\x00\x00")


def test_same_seed_same_bytes_different_seed_different(tmp_path, micro_cfg_file):
    a = init_weights_file(micro_cfg_file, 5, tmp_path / "a.weights")
    b = init_weights_file(micro_cfg_file, 5, tmp_path / "b.weights")
    c = init_weights_file(micro_cfg_file, 6, tmp_path / "c.weights")
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_sidecar_says_untrained_and_matches_the_file(tmp_path, micro_cfg_file):
    w = init_weights_file(micro_cfg_file, 9, tmp_path / "w.weights")
    side = json.loads(sidecar_path(w).read_text())
    assert side["trained"] is False and side["seed"] == 9
    assert side["sha256"] == sha256_file(w) and side["bytes"] == w.stat().st_size
    assert side["cfg_sha256"] == sha256_file(micro_cfg_file)


def test_writer_rejects_params_that_do_not_fit(tmp_path, micro_cfg_file):
    cfg = DarknetCfg.from_file(micro_cfg_file)
    params = init_params(cfg, 0)
    with pytest.raises(ValueError, match="convolutional layers"):
        write_darknet_weights(tmp_path / "x.weights", cfg, params[:-1])
    bad = list(params)
    bad[0] = ConvParams(bad[0].biases, bad[0].weights[:, :1], bad[0].bn_scales, bad[0].bn_mean, bad[0].bn_var)
    with pytest.raises(ValueError, match="expected kernel"):
        write_darknet_weights(tmp_path / "x.weights", cfg, bad)
    bad[0] = ConvParams(params[0].biases, params[0].weights)
    with pytest.raises(ValueError, match="BN params missing"):
        write_darknet_weights(tmp_path / "x.weights", cfg, bad)


def test_init_rejects_bad_seed(micro_cfg_file):
    cfg = DarknetCfg.from_file(micro_cfg_file)
    for seed in (-1, 1.5, True):
        with pytest.raises(ValueError, match="seed"):
            init_params(cfg, seed)  # type: ignore[arg-type]


def test_init_scheme_damps_residual_branches_and_heads():
    cfg = DarknetCfg(micro_cfg(64, 64))
    params = init_params(cfg, 0)
    by_index = {spec.index: p for spec, p in zip(cfg.convs, params, strict=True)}
    feeds_shortcut = [i - 1 for i, s in enumerate(cfg.layers) if s.type == "shortcut"]
    assert feeds_shortcut
    for i in feeds_shortcut:
        assert by_index[i].bn_scales.max() <= 0.12
    for head in cfg.yolo_heads:
        p = by_index[head.input_index]
        assert p.bn_scales is None and not p.biases.any()


def test_ensure_model_reuses_fresh_files_and_regenerates_stale(tmp_path):
    cfg = tmp_path / "t.cfg"
    cfg.write_text(yolov4_tiny_cfg(channels=1, classes=1))
    files = ensure_model("", 0, "", cfg_path=cfg, out_dir=tmp_path / "gen", seed=2)
    assert files.weights.is_file() and files.onnx.is_file()
    mtime = files.weights.stat().st_mtime_ns
    again = ensure_model("", 0, "", cfg_path=cfg, out_dir=tmp_path / "gen", seed=2)
    assert again == files and files.weights.stat().st_mtime_ns == mtime  # reused
    files.weights.write_bytes(files.weights.read_bytes()[:100])  # damaged
    ensure_model("", 0, "", cfg_path=cfg, out_dir=tmp_path / "gen", seed=2)
    check_weights_file(files.weights, DarknetCfg.from_file(cfg))  # regenerated: valid again
