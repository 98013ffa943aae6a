"""ONNX export built from cfg + weights, and the PyTorch model built from the same cfg."""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from ldvrl_bench.yolo.cfgs import micro_cfg, yolov4_tiny_cfg
from ldvrl_bench.yolo.files import export_onnx_file, init_weights_file
from ldvrl_bench.yolo.model import DarknetYolo
from ldvrl_bench.yolo.onnx_export import build_onnx, fold_batch_norm
from ldvrl_bench.yolo.weights_io import ConvParams, init_params
from ldvrl_runtime.detectors import DarknetYoloDetector, OnnxYoloDetector
from ldvrl_runtime.detectors.darknet_cfg import DARKNET_BN_EPS, DarknetCfg
from ldvrl_runtime.detectors.onnx_yolo import META_CFG, META_TRAINED


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    out = {}
    for name, text in (("micro", micro_cfg(128, 96, channels=3, classes=2)),
                       ("tiny", yolov4_tiny_cfg(128, 96, channels=1, classes=1))):
        cfg = d / f"{name}.cfg"
        cfg.write_text(text)
        w = init_weights_file(cfg, 4, d / f"{name}.weights")
        out[name] = (cfg, w, export_onnx_file(cfg, w, d / f"{name}.onnx", dynamic_size=True))
    return out


def _session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def test_export_is_deterministic(files, tmp_path):
    cfg, w, first = files["micro"]
    again = export_onnx_file(cfg, w, tmp_path / "again.onnx", dynamic_size=True)
    assert again.read_bytes() == first.read_bytes()


def test_metadata_carries_the_cfg_and_the_untrained_flag(files):
    cfg, _, path = files["micro"]
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert DarknetCfg(meta[META_CFG]).param_count == DarknetCfg.from_file(cfg).param_count
    assert meta[META_TRAINED] == "false"


def test_graph_outputs_are_the_raw_heads_in_cfg_order(files):
    cfg_path, _, path = files["tiny"]
    cfg = DarknetCfg.from_file(cfg_path)
    s = _session(path)
    assert [o.name for o in s.get_outputs()] == ["head_0", "head_1"]
    outs = s.run(None, {"images": np.zeros((1, 1, 96, 128), np.float32)})
    assert [o.shape for o in outs] == [(1, 18, 3, 4), (1, 18, 6, 8)]
    assert [o.shape[2:] for o in outs] == [(96 // h.stride, 128 // h.stride) for h in cfg.layout().heads]


def test_fold_batch_norm_matches_conv_then_bn():
    rng = np.random.default_rng(0)
    p = ConvParams(rng.normal(size=4).astype(np.float32), rng.normal(size=(4, 2, 3, 3)).astype(np.float32),
                   rng.uniform(0.5, 2, 4).astype(np.float32), rng.normal(size=4).astype(np.float32),
                   rng.uniform(0.1, 2, 4).astype(np.float32))
    w, b = fold_batch_norm(p)
    x = torch.from_numpy(rng.normal(size=(1, 2, 5, 5)).astype(np.float32))
    conv = torch.nn.functional.conv2d(x, torch.from_numpy(p.weights))
    ref = torch.nn.functional.batch_norm(conv, torch.from_numpy(p.bn_mean), torch.from_numpy(p.bn_var),
                                         torch.from_numpy(p.bn_scales), torch.from_numpy(p.biases),
                                         eps=DARKNET_BN_EPS)
    folded = torch.nn.functional.conv2d(x, torch.from_numpy(w), torch.from_numpy(b))
    np.testing.assert_allclose(folded.numpy(), ref.numpy(), atol=1e-5)


def test_build_rejects_a_size_that_does_not_fit():
    cfg = DarknetCfg(micro_cfg(64, 64))
    with pytest.raises(ValueError, match="multiple of 32"):
        build_onnx(cfg, init_params(cfg, 0), size=(64, 72))
    with pytest.raises(ValueError, match="parameter sets"):
        build_onnx(cfg, init_params(cfg, 0)[:2])


@pytest.mark.parametrize("name", ["micro", "tiny"])
def test_torch_model_matches_opencv_and_onnx(files, name):
    """Three implementations of the cfg (OpenCV's importer, our ONNX graph, our PyTorch model) agree."""
    cfg_path, w, onnx_path = files[name]
    cfg = DarknetCfg.from_file(cfg_path)
    model = DarknetYolo(cfg).eval()
    model.load_darknet_weights(w)
    cv = DarknetYoloDetector(cfg_path, w)
    rng = np.random.default_rng(1)
    blob = rng.uniform(0, 1, (1, cfg.channels, 96, 128)).astype(np.float32)
    with torch.no_grad():
        theirs = [t.numpy() for t in model(torch.from_numpy(blob))]
    cv.net.setInput(blob)
    opencv = list(cv.net.forward(cv.output_names))
    onnx_out = _session(onnx_path).run(None, {"images": blob})
    for t, c, o in zip(theirs, opencv, onnx_out, strict=True):
        np.testing.assert_allclose(t, c, atol=1e-4)
        np.testing.assert_allclose(t, o, atol=1e-4)


def test_torch_model_writes_back_the_same_weights_and_exports(files, tmp_path):
    cfg_path, w, _ = files["micro"]
    model = DarknetYolo(DarknetCfg.from_file(cfg_path))
    model.load_darknet_weights(w)
    back = model.save_darknet_weights(tmp_path / "back.weights")
    assert back.read_bytes() == w.read_bytes()
    with torch.no_grad():  # a "trained" change survives the round trip into ONNX Runtime
        model.conv_blocks()[0].conv.weight.mul_(0.5)
    model.save_darknet_weights(tmp_path / "changed.weights")
    onnx_path = export_onnx_file(cfg_path, tmp_path / "changed.weights", tmp_path / "changed.onnx")
    blob = np.random.default_rng(2).uniform(0, 1, (1, 3, 96, 128)).astype(np.float32)
    with torch.no_grad():
        ref = [t.numpy() for t in model.eval()(torch.from_numpy(blob))]
    for r, o in zip(ref, _session(onnx_path).run(None, {"images": blob}), strict=True):
        np.testing.assert_allclose(r, o, atol=1e-4)


def test_onnx_detector_reads_only_the_onnx_file(files, tmp_path):
    _, _, onnx_path = files["tiny"]
    alone = tmp_path / "alone.onnx"
    alone.write_bytes(onnx_path.read_bytes())  # no cfg, weights or sidecar next to it
    det = OnnxYoloDetector(alone, conf_threshold=0.05)
    assert det.cfg.classes == 1 and det.input_kind.value == "depth"
    assert det.detect(np.full((72, 128), 7.0, np.float32)) is not None
