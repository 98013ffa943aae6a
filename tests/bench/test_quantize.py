"""Reduced-precision variants: the blockwise int8 rewrite against a numpy reference, and a tiny run's rows."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
import torch
from onnx import TensorProto, helper, numpy_helper

from ldvrl_bench.agents.networks import NetworkConfig, QNetwork
from ldvrl_bench.bench import quantize as qz
from ldvrl_bench.models.export import export_onnx_bytes, onnx_metadata, ort_session
from ldvrl_runtime.actions import ActionSpeeds
from ldvrl_runtime.frames import FrameSpec


def _gemm_model(path, w: np.ndarray, b: np.ndarray) -> None:
    n, k = w.shape
    g = helper.make_graph([helper.make_node("Gemm", ["x", "w", "b"], ["y"], transB=1)], "fc",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", k])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["batch", n])],
                          [numpy_helper.from_array(w, "w"), numpy_helper.from_array(b, "b")])
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]), str(path))


def test_blockwise_int8_equals_the_dequantised_weights(tmp_path):
    rng = np.random.default_rng(0)
    k, n = 300, 5  # K not a multiple of the block: the last block is zero-padded
    w = rng.normal(size=(n, k)).astype(np.float32)
    w[0, :128] = 0.0  # an all-zero block (scale 1, codes 128)
    b = rng.normal(size=n).astype(np.float32)
    src, dst = tmp_path / "fc.onnx", tmp_path / "fc-int8.onnx"
    _gemm_model(src, w, b)
    assert qz.blockwise_int8(src, dst, block_size=128, min_k=256, accuracy_level=0) == 1
    m = onnx.load(str(dst))
    assert [nd.op_type for nd in m.graph.node] == ["MatMulNBits", "Add"]
    assert "w" not in {i.name for i in m.graph.initializer}  # the fp32 weights are gone
    codes = numpy_helper.to_array(next(i for i in m.graph.initializer if i.name.endswith("int8_blocks")))
    assert codes.shape == (5, 3, 128) and codes.dtype == np.uint8
    assert np.all(codes[0, 0] == 128)
    # reference: per (row, block) scale = max|w| / 127, codes round(w / scale)
    padded = np.zeros((n, 384), np.float32)
    padded[:, :k] = w
    blocks = padded.reshape(n, 3, 128)
    scale = np.abs(blocks).max(-1, keepdims=True) / 127.0
    scale[scale == 0] = 1.0
    deq = (np.rint(blocks / scale) * scale).reshape(n, 384)[:, :k]
    x = rng.normal(size=(4, k)).astype(np.float32)
    (y,) = ort_session(dst).run(["y"], {"x": x})
    np.testing.assert_allclose(y, x @ deq.T + b, rtol=1e-4, atol=1e-4)


def test_a_weight_two_gemms_read_is_packed_once_and_both_read_the_same_blocks(tmp_path):
    """A mirrored ensemble runs each network on the frames and on their flip: two Gemms, one weight. The rewrite
    must leave one initializer per name (ONNX requires unique names; a copy per use also doubled the file)."""
    rng = np.random.default_rng(1)
    k, n = 256, 3
    w, b = rng.normal(size=(n, k)).astype(np.float32), rng.normal(size=n).astype(np.float32)
    g = helper.make_graph([helper.make_node("Gemm", ["x", "w", "b"], ["y1"], transB=1),
                           helper.make_node("Gemm", ["x2", "w", "b"], ["y2"], transB=1)], "shared",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", k]),
                           helper.make_tensor_value_info("x2", TensorProto.FLOAT, ["batch", k])],
                          [helper.make_tensor_value_info("y1", TensorProto.FLOAT, ["batch", n]),
                           helper.make_tensor_value_info("y2", TensorProto.FLOAT, ["batch", n])],
                          [numpy_helper.from_array(w, "w"), numpy_helper.from_array(b, "b")])
    src, dst = tmp_path / "shared.onnx", tmp_path / "shared-int8.onnx"
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]), str(src))
    assert qz.blockwise_int8(src, dst, block_size=128, min_k=256, accuracy_level=0) == 2
    m = onnx.load(str(dst))
    names = [i.name for i in m.graph.initializer]
    assert sorted(names) == ["b", "w.block_scales", "w.int8_blocks"]
    onnx.checker.check_model(m)
    x = rng.normal(size=(2, k)).astype(np.float32)
    y1, y2 = ort_session(dst).run(["y1", "y2"], {"x": x, "x2": x[::-1].copy()})
    np.testing.assert_array_equal(y1, y2[::-1])  # the same packed weights on the same rows


def test_layers_below_min_k_are_left_alone(tmp_path):
    src, dst = tmp_path / "fc.onnx", tmp_path / "out.onnx"
    _gemm_model(src, np.ones((2, 64), np.float32), np.zeros(2, np.float32))
    assert qz.blockwise_int8(src, dst, min_k=4096) == 0
    assert [nd.op_type for nd in onnx.load(str(dst)).graph.node] == ["Gemm"]


@pytest.fixture(scope="module")
def tiny_onnx(tmp_path_factory):
    spec = FrameSpec(width=64, height=36)
    torch.manual_seed(0)
    net = QNetwork(spec, NetworkConfig(conv_layers=((4, 5, 4), (8, 3, 2)), fc_dims=(32, 16), head_hidden=(16,)))
    path = tmp_path_factory.mktemp("q") / "tiny.onnx"
    path.write_bytes(export_onnx_bytes(net.eval(), onnx_metadata(spec, "stack", 8, ActionSpeeds(), "dqn", "t", "0")))
    rng = np.random.default_rng(1)
    states = {k: (rng.random((n, 5, 36, 64), dtype=np.float32), rng.random((n, 4), dtype=np.float32))
              for k, n in (("calib", 16), ("test", 24))}
    return path, states


def test_tiny_run_records_every_variant_and_keeps_fp32_when_none_wins(tiny_onnx):
    path, states = tiny_onnx
    res = qz.run_quantize(path, "unused.pt", states=states, min_time_s=0.0, rounds=1,
                          variants=("int8-blockwise-fc", "int8-dynamic-fc", "fp16", "bf16"))
    rows = {r["name"]: r for r in res["variants"]}
    assert list(rows) == ["fp32", "int8-blockwise-fc", "int8-dynamic-fc", "fp16", "bf16"]
    assert rows["fp32"]["agreement"] == 1.0 and rows["fp32"]["max_abs_dq"] == 0.0
    assert rows["fp32"]["latency_vs_fp32"] == 1.0
    # the tiny network has no layer with K >= 4096: the blockwise row fails, with the reason, and the rest run
    assert "no fully connected layer with K >= 4096" in rows["int8-blockwise-fc"]["error"]
    assert rows["fp16"]["error"] is None and rows["fp16"]["n_test_states"] == 24
    probe = qz.bf16_probe()
    assert (rows["bf16"]["error"] is None) == (probe is None)
    if probe is not None:
        assert "bfloat16" in rows["bf16"]["error"]
    for name in ("int8-dynamic-fc", "fp16"):
        assert 0.0 <= rows[name]["agreement"] <= 1.0 and rows[name]["p50_ms"] > 0
    winners = [r for r in res["variants"][1:] if r.get("latency_vs_fp32", 9) < 1 and r["agreement"] >= 0.99]
    assert res["recommended"] == (min(winners, key=lambda r: r["latency_vs_fp32"])["name"] if winners else "fp32")


def test_unknown_variant_and_missing_model(tmp_path, tiny_onnx):
    with pytest.raises(ValueError, match="unknown variant 'int4'"):
        qz.make_variant("int4", tiny_onnx[0], tmp_path / "x.onnx", tiny_onnx[1]["calib"], "depth_frames")
    with pytest.raises(ValueError, match="does not exist"):
        qz.run_quantize(tmp_path / "none.onnx", "x.pt", states=tiny_onnx[1])


def test_cli_missing_model_is_one_line(tmp_path):
    from typer.testing import CliRunner

    from ldvrl_bench.cli import app

    r = CliRunner().invoke(app, ["bench", "quantize", "--model", str(tmp_path / "none.onnx")])
    assert r.exit_code == 2
    assert r.output.strip().splitlines() == [f"error: --model {tmp_path / 'none.onnx'} does not exist (export one "
                                             "with `ldvrl-bench export`)"]


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["int8-static-qop", "int8-static-qdq"])
def test_the_shipped_models_static_variants_load_and_calibrate_without_a_warning(variant, tmp_path, caplog):
    """The shipped policy is an ensemble whose vote (Less, Where, Concat) ORT's default op list tried to quantise:
    a 9-line protobuf dump in the log for both formats, and a QOperator model ORT refused to load."""
    import logging

    import onnxruntime as ort

    from ldvrl_bench.bench.quantize import make_variant
    from ldvrl_runtime.paths import shipped_file

    model = shipped_file("dqn.onnx")
    rng = np.random.default_rng(0)
    calib = (rng.random((4, 5, 72, 128), dtype=np.float32), rng.random((4, 4), dtype=np.float32))
    with caplog.at_level(logging.WARNING):
        out = make_variant(variant, model, tmp_path / f"{variant}.onnx", calib, "depth_frames")
    assert [r.getMessage()[:60] for r in caplog.records if r.levelno >= logging.WARNING] == []
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    feed = {"depth_frames": calib[0][:1], "bounding_box": calib[1][:1]}
    q = sess.run(["q_values"], feed)[0]
    q32 = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"]).run(["q_values"], feed)[0]
    assert q.shape == q32.shape == (1, 8) and np.isfinite(q).all()
