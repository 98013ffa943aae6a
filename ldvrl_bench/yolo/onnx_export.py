"""Darknet cfg + weights -> ONNX, built node by node with ``onnx.helper``.

Why not ``torch.onnx.export``: on torch 2.13 the default (dynamo) exporter needs ``onnxscript``,
which is not installed, and the legacy TorchScript exporter (``dynamo=False``) works but is
deprecated. Building the graph from the cfg directly needs neither torch nor an exporter, gives the
same bytes for the same cfg and weights, and reads exactly what OpenCV's darknet importer reads, so
the OpenCV and ONNX Runtime paths run the same numbers by construction. The PyTorch model
(``ldvrl_bench.yolo.model``) exports through this module too: its state is written as darknet
weights first (``DarknetYolo.save_darknet_weights``), so there is one export path.

Graph: input ``images`` (1, C, H, W) float32 in [0, 1] (H and W fixed, or symbolic with
``dynamic_size``); outputs ``head_0``, ``head_1``... = the raw convolutions feeding each ``[yolo]``
layer, in cfg order (decoded by ``ldvrl_runtime.detectors.yolo``). Batch norm is folded into the
convolutions with darknet's epsilon (1e-6). Opset 18 (``Mish`` is an ONNX operator since 18).
The cfg text travels in the model metadata (``ldvrl.darknet_cfg``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from ldvrl_bench.yolo.weights_io import ConvParams, read_darknet_weights
from ldvrl_runtime.detectors.darknet_cfg import DARKNET_BN_EPS, DarknetCfg
from ldvrl_runtime.detectors.onnx_yolo import META_CFG, META_TRAINED, META_WEIGHTS_SHA
from ldvrl_runtime.detectors.yolo_layout import check_net_size
from ldvrl_runtime.fileio import write_bytes_atomic

OPSET = 18
IR_VERSION = 8  # accepted by every onnxruntime >= 1.14
INPUT_NAME = "images"


def fold_batch_norm(p: ConvParams, eps: float = DARKNET_BN_EPS) -> tuple[np.ndarray, np.ndarray]:
    """Fold a conv's BN into its kernel and bias (inference form), computed in float64.

    Args:
        p: the conv's parameters.
        eps: BN epsilon (darknet's inference epsilon by default).

    Returns:
        (kernel, bias) float32.
    """
    if p.bn_scales is None:
        return p.weights.astype(np.float32), p.biases.astype(np.float32)
    k = p.bn_scales.astype(np.float64) / np.sqrt(p.bn_var.astype(np.float64) + eps)  # type: ignore[union-attr]
    w = p.weights.astype(np.float64) * k[:, None, None, None]
    b = p.biases.astype(np.float64) - p.bn_mean.astype(np.float64) * k  # type: ignore[union-attr]
    return w.astype(np.float32), b.astype(np.float32)


def build_onnx(cfg: DarknetCfg, params: list[ConvParams], *, size: tuple[int, int] | None = None,
               dynamic_size: bool = False, metadata: dict[str, str] | None = None) -> onnx.ModelProto:
    """The ONNX model of ``cfg`` with ``params``.

    Args:
        cfg: the darknet cfg.
        params: one ConvParams per conv layer (``read_darknet_weights`` or ``init_params``).
        size: fixed input (width, height); None = the cfg's ``[net]`` size. Ignored for the graph
            shape when ``dynamic_size`` (then only recorded in the embedded cfg).
        dynamic_size: symbolic height/width, so one file serves every input size.
        metadata: extra ``metadata_props`` (the cfg text is always added).

    Returns:
        A checked ``onnx.ModelProto``.
    """
    w, h = (cfg.width, cfg.height) if size is None else (int(size[0]), int(size[1]))
    check_net_size(w, h)
    shapes = cfg.layer_shapes(w, h)  # validates that the size fits
    if len(params) != len(cfg.convs):
        raise ValueError(f"{cfg.source}: {len(cfg.convs)} conv layers but {len(params)} parameter sets")
    nodes: list[onnx.NodeProto] = []
    inits: list[onnx.TensorProto] = []
    outs: list[str] = []  # output tensor name of each layer
    conv_iter = iter(zip(cfg.convs, params, strict=True))
    prev = INPUT_NAME

    def const(name: str, arr: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(arr, name))
        return name

    for i, sec in enumerate(cfg.layers):
        name = f"layer{i:03d}_{sec.type[:4]}"
        if sec.type == "convolutional":
            spec, p = next(conv_iter)
            kernel, bias = fold_batch_norm(p)
            y = f"{name}_conv" if spec.activation != "linear" else name
            nodes.append(helper.make_node(
                "Conv", [prev, const(f"{name}.weight", kernel), const(f"{name}.bias", bias)], [y],
                name=f"{name}_conv", kernel_shape=[spec.size, spec.size], strides=[spec.stride, spec.stride],
                pads=[spec.padding] * 4, group=spec.groups))
            acts: dict[str, tuple[str, dict[str, Any]]] = {
                "leaky": ("LeakyRelu", {"alpha": 0.1}), "mish": ("Mish", {}), "relu": ("Relu", {}),
                "logistic": ("Sigmoid", {})}
            act = acts.get(spec.activation)
            if act is not None:
                nodes.append(helper.make_node(act[0], [y], [name], name=f"{name}_{spec.activation}", **act[1]))
            cur = name
        elif sec.type == "maxpool":
            size_, stride = sec.get_int("size", 1), sec.get_int("stride", 1)
            pad = sec.get_int("padding", size_ - 1)
            begin = pad // 2  # darknet offsets the window by -padding/2 and pads the rest at the end
            nodes.append(helper.make_node("MaxPool", [prev], [name], name=name, kernel_shape=[size_, size_],
                                          strides=[stride, stride], pads=[begin, begin, pad - begin, pad - begin]))
            cur = name
        elif sec.type == "upsample":
            s = float(sec.get_int("stride", 2))
            scales = const(f"{name}.scales", np.array([1.0, 1.0, s, s], dtype=np.float32))
            nodes.append(helper.make_node("Resize", [prev, "", scales], [name], name=name, mode="nearest",
                                          coordinate_transformation_mode="asymmetric", nearest_mode="floor"))
            cur = name
        elif sec.type == "route":
            srcs = [outs[j] for j in cfg.route_sources(i)]
            groups, group_id = sec.get_int("groups", 1), sec.get_int("group_id", 0)
            joined = srcs[0]
            if len(srcs) > 1:
                joined = name if groups == 1 else f"{name}_cat"
                nodes.append(helper.make_node("Concat", srcs, [joined], name=f"{name}_cat", axis=1))
            if groups > 1:
                c = cfg.layer_channels(i)
                nodes.append(helper.make_node(
                    "Slice", [joined, const(f"{name}.starts", np.array([group_id * c], dtype=np.int64)),
                              const(f"{name}.ends", np.array([(group_id + 1) * c], dtype=np.int64)),
                              const(f"{name}.axes", np.array([1], dtype=np.int64))], [name], name=f"{name}_slice"))
                joined = name
            cur = joined
        elif sec.type == "shortcut":
            nodes.append(helper.make_node("Add", [prev, outs[cfg.shortcut_source(i)]], [name], name=name))
            cur = name
        else:  # yolo: the graph output is the conv feeding it
            cur = prev
        outs.append(cur)
        prev = cur

    height: int | str = "height" if dynamic_size else h
    width: int | str = "width" if dynamic_size else w
    inputs = [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, [1, cfg.channels, height, width])]
    outputs = []
    for k, head in enumerate(cfg.yolo_heads):
        out_name = f"head_{k}"
        nodes.append(helper.make_node("Identity", [outs[head.input_index]], [out_name], name=f"{out_name}_out"))
        gh: int | str = f"height/{head.stride}" if dynamic_size else shapes[head.input_index].height
        gw: int | str = f"width/{head.stride}" if dynamic_size else shapes[head.input_index].width
        outputs.append(helper.make_tensor_value_info(out_name, TensorProto.FLOAT,
                                                     [1, head.n_anchors * (head.classes + 5), gh, gw]))
    graph = helper.make_graph(nodes, "darknet_yolo", inputs, outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="ldvrl-bench", producer_version="1")
    model.ir_version = IR_VERSION
    meta = {META_CFG: cfg.with_size(w, h) if size is not None else cfg.text}
    meta.update(metadata or {})
    for key, value in sorted(meta.items()):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    return model


def export_onnx(cfg_path: str | os.PathLike[str], weights_path: str | os.PathLike[str],
                out_path: str | os.PathLike[str], *, size: tuple[int, int] | None = None,
                dynamic_size: bool = False, trained: bool | None = None,
                weights_sha256: str | None = None) -> Path:
    """Export darknet cfg + weights to an ONNX file (atomically).

    Args:
        cfg_path: the ``.cfg``.
        weights_path: the ``.weights`` (validated against the cfg).
        out_path: destination ``.onnx``.
        size: fixed input (width, height); None = the cfg's size.
        dynamic_size: symbolic input height/width instead.
        trained: recorded as ``ldvrl.trained`` ("true"/"false"/"unknown").
        weights_sha256: recorded as ``ldvrl.weights_sha256`` when given.

    Returns:
        The written path.
    """
    cfg = DarknetCfg.from_file(cfg_path)
    _, params = read_darknet_weights(weights_path, cfg)
    meta = {META_TRAINED: "unknown" if trained is None else str(bool(trained)).lower()}
    if weights_sha256:
        meta[META_WEIGHTS_SHA] = weights_sha256
    model = build_onnx(cfg, params, size=size, dynamic_size=dynamic_size, metadata=meta)
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(out, model.SerializeToString())
    return out
