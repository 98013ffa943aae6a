"""The generated cfgs: fidelity to the published architectures, the shipped files, the parser's errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ldvrl_bench.yolo.cfgs import (
    ARCHITECTURES,
    CLASS_COUNTS,
    cfg_text,
    micro_cfg,
    write_shipped_cfgs,
    yolov4_cfg,
    yolov4_tiny_cfg,
)
from ldvrl_runtime.detectors.darknet_cfg import DarknetCfg
from ldvrl_runtime.detectors.model_files import sha256_file, update_dir_manifest
from ldvrl_runtime.detectors.registry import shipped_cfg_name
from ldvrl_runtime.detectors.yolo_layout import parse_size
from ldvrl_runtime.frames import INPUT_KINDS

WEIGHTS_DIR = Path(__file__).resolve().parents[2] / "weights"

# Sizes of the darknet authors' published files (AlexeyAB/darknet releases): yolov4-tiny.weights and
# yolov4.weights, both 80 classes, RGB: 20-byte header + 4 bytes per parameter. Matching them checks
# every layer's filters, kernel and BN flag, because any difference changes the parameter count.
PUBLISHED_BYTES = {"yolov4-tiny": 24_251_276, "yolov4": 257_717_640}
PUBLISHED_LAYERS = {"yolov4-tiny": 38, "yolov4": 162}


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_parameter_count_matches_the_published_weights_file(arch):
    cfg = DarknetCfg(cfg_text(arch, width=416, height=416, channels=3, classes=80))
    assert 20 + 4 * cfg.param_count == PUBLISHED_BYTES[arch]
    assert len(cfg.layers) == PUBLISHED_LAYERS[arch]


def test_published_head_layout():
    tiny = DarknetCfg(yolov4_tiny_cfg(416, 416))
    assert [h.layer_index for h in tiny.yolo_heads] == [30, 37]
    assert [h.stride for h in tiny.yolo_heads] == [32, 16]
    assert tiny.yolo_heads[1].anchors.tolist() == [[23, 27], [37, 58], [81, 82]]  # mask 1,2,3 as published
    v4 = DarknetCfg(yolov4_cfg(416, 416))
    assert [h.layer_index for h in v4.yolo_heads] == [139, 150, 161]
    assert [h.stride for h in v4.yolo_heads] == [8, 16, 32]
    assert [h.scale_x_y for h in v4.yolo_heads] == [1.2, 1.1, 1.05]
    # The published cfg's absolute routes ("layers = 85", "layers = 54") and its long relative ones
    # ("-1, -16", "-1, -37"); its comment gives the strides: 54 -> 52x52, 85 -> 26x26, 104 -> 13x13 at 416.
    assert [v4.route_sources(i) for i in (119, 129, 142, 153)] == [[85], [54], [141, 126], [152, 116]]
    shapes = v4.layer_shapes()
    assert [(shapes[i].height, shapes[i].channels) for i in (54, 85, 104)] == [(52, 256), (26, 512), (13, 1024)]


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_channels_and_classes_change_only_the_first_conv_and_the_heads(arch):
    rgb80 = DarknetCfg(cfg_text(arch, channels=3, classes=80))
    depth1 = DarknetCfg(cfg_text(arch, channels=1, classes=1))
    first = rgb80.convs[0]
    heads = {h.input_index for h in rgb80.yolo_heads}
    diff = (first.n_params - depth1.convs[0].n_params) + sum(
        a.n_params - b.n_params for a, b in zip(rgb80.convs, depth1.convs, strict=True) if a.index in heads)
    assert rgb80.param_count - depth1.param_count == diff
    assert first.n_weights == 3 * depth1.convs[0].n_weights
    assert depth1.classes == 1 and depth1.channels == 1


def test_default_size_is_a_padded_frame():
    cfg = DarknetCfg(cfg_text("yolov4-tiny"))
    assert (cfg.width, cfg.height) == (128, 96)
    assert [(96 // h.stride, 128 // h.stride) for h in cfg.layout().heads] == [(3, 4), (6, 8)]


def test_shipped_cfgs_are_what_the_generator_writes(tmp_path):
    fresh = write_shipped_cfgs(tmp_path)
    assert len(fresh) == len(ARCHITECTURES) * len(CLASS_COUNTS) * len(INPUT_KINDS) == 8
    for name in fresh:
        assert (WEIGHTS_DIR / name).read_bytes() == (tmp_path / name).read_bytes(), (
            f"weights/{name} is stale: run `ldvrl-bench weights cfgs --out weights`")
    shipped = json.loads((WEIGHTS_DIR / "manifest.json").read_text())["files"]
    regenerated = json.loads((tmp_path / "manifest.json").read_text())["files"]
    assert {n: shipped[n] for n in fresh} == regenerated


def test_regenerating_cfgs_keeps_other_manifest_entries(tmp_path):
    (tmp_path / "model.pt").write_bytes(b"trained")
    update_dir_manifest(tmp_path, ["model.pt"])
    write_shipped_cfgs(tmp_path)
    files = json.loads((tmp_path / "manifest.json").read_text())["files"]
    assert "model.pt" in files and len(files) == 9
    (tmp_path / "model.pt").unlink()
    write_shipped_cfgs(tmp_path)
    assert "model.pt" not in json.loads((tmp_path / "manifest.json").read_text())["files"]


def test_manifest_lists_every_shipped_file_with_its_sha256():
    manifest = json.loads((WEIGHTS_DIR / "manifest.json").read_text())
    shipped = sorted(p.name for p in WEIGHTS_DIR.iterdir() if p.is_file() and p.name != "manifest.json")
    assert sorted(manifest["files"]) == shipped
    for name, entry in manifest["files"].items():
        assert entry["sha256"] == sha256_file(WEIGHTS_DIR / name)


def test_shipped_names():
    assert shipped_cfg_name("yolov4", 80, "depth") == "yolov4-80cls-depth.cfg"
    with pytest.raises(ValueError, match="input_kind"):
        shipped_cfg_name("yolov4", 80, "ir")


@pytest.mark.parametrize("kwargs, match", [({"width": 100}, "multiple of 32"), ({"channels": 2}, "channels"),
                                           ({"classes": 0}, "classes")])
def test_generator_rejects_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        yolov4_tiny_cfg(**kwargs)
    with pytest.raises(ValueError, match="unknown architecture"):
        cfg_text("yolov5")


def test_with_size_rewrites_only_the_net_size():
    cfg = DarknetCfg(micro_cfg(64, 64))
    text = cfg.with_size(256, 160)
    again = DarknetCfg(text)
    assert (again.width, again.height) == (256, 160)
    assert again.param_count == cfg.param_count
    assert len(text.splitlines()) == len(cfg.text.splitlines())


def test_layer_shapes_detect_a_size_that_does_not_fit():
    cfg = DarknetCfg(yolov4_tiny_cfg())
    with pytest.raises(ValueError, match="multiple of 32"):
        cfg.layer_shapes(128, 72)  # the known failure: 72 is not a multiple of 32


@pytest.mark.parametrize("text, match", [
    ("[convolutional]\nfilters=3\n", r"\[net\]"),
    ("[net]\nwidth=64\nheight=64\n", "no layers"),
    ("[net]\nwidth=64\nheight=64\n[lstm]\n", r"\[lstm\].*not supported"),
    ("[net]\nwidth=64\nheight=64\n[convolutional]\nfilters=x\n", "not an integer"),
    ("[net]\nwidth=64\nheight=64\n[convolutional]\nfilters=8\nsize=1\nactivation=gelu\n", "activation"),
    ("[net]\nwidth=64\nheight=64\n[convolutional]\nfilters=8\nsize=1\n[route]\nlayers=3\n", "not an earlier"),
    ("[net]\nwidth=64\nheight=64\n[convolutional]\nfilters=8\nsize=1\nactivation=linear\n"
     "[yolo]\nmask=0\nanchors=1,1\nclasses=2\nnum=1\n", "filters=8, but 1 anchors"),
    ("[net]\nwidth=64\nheight=64\n[convolutional]\nfilters=8\nsize=1\n", r"no \[yolo\]"),
    ("[net\nwidth=64\n", "malformed section"),
    ("[net]\nwidth\n", "key=value"),
])
def test_parser_errors_are_clear(text, match):
    with pytest.raises(ValueError, match=match):
        DarknetCfg(text)


def test_parse_size():
    assert parse_size("128x96") == (128, 96)
    assert parse_size("416X416") == (416, 416)
    for bad in ("128", "128x72", "axb", "-32x32"):
        with pytest.raises(ValueError):
            parse_size(bad)


def test_from_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="ldvrl-bench weights cfgs"):
        DarknetCfg.from_file(tmp_path / "missing.cfg")
    lfs = tmp_path / "lfs.cfg"
    lfs.write_text("version https://git-lfs.github.com/spec/v1\n")
    with pytest.raises(ValueError, match="git-LFS"):
        DarknetCfg.from_file(lfs)
    binary = tmp_path / "bin.cfg"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ValueError, match="not a text"):
        DarknetCfg.from_file(binary)
