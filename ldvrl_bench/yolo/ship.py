"""Shipping a trained detector: one fp16 ONNX file per input kind, and the darknet ``.weights`` made from it.

Why this scheme: YOLOv4-tiny at 1 class has 5.9 M parameters, 23.5 MB per fp32 file; ``.weights`` + ``.onnx``
for two input kinds would put 94 MB into git. We ship, per kind, ``weights/NAME.onnx`` with every
convolution's kernel and bias stored as float16 (11.8 MB; a ``Cast`` to float32 in front of each, which ONNX
Runtime folds away at load, so the graph computes in float32 with float32 inputs and outputs, and
``OnnxYoloDetector`` loads it as any other export), and ``weights/NAME.cfg``. The darknet ``.weights`` for
OpenCV DNN is regenerated from that ONNX file on demand into THE cache (``ldvrl-bench darknet-detector``):
the same float16 values widened to float32, batch norm already folded (written as an identity batch norm:
scale 1, mean 0, variance ``1 - eps``), so OpenCV, ONNX Runtime and PyTorch compute the same network. The
mAP recorded in the manifest is measured on the shipped file itself.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from ldvrl_bench.yolo.onnx_export import build_onnx
from ldvrl_bench.yolo.weights_io import ConvParams, read_darknet_weights, write_darknet_weights
from ldvrl_runtime import paths
from ldvrl_runtime.detectors.darknet_cfg import DARKNET_BN_EPS, DarknetCfg
from ldvrl_runtime.detectors.model_files import read_sidecar, sha256_file, sidecar_path, update_dir_manifest
from ldvrl_runtime.detectors.onnx_yolo import META_CFG, META_TRAINED, META_WEIGHTS_SHA
from ldvrl_runtime.fileio import atomic_open, write_bytes_atomic, write_json_atomic
from ldvrl_runtime.paths import portable_path

FP16_SUFFIX = "_fp16"
#: The identity batch norm of a regenerated ``.weights``: 1 / sqrt(var + eps) = 1 in float32.
IDENTITY_BN_VAR = np.float32(1.0 - DARKNET_BN_EPS)
META_DATASET_SHA = "ldvrl.dataset_manifest_sha256"


def to_fp16_storage(model: onnx.ModelProto) -> onnx.ModelProto:
    """Store the conv kernels and biases of ``model`` as float16, each widened back by a ``Cast`` node.

    Every other tensor (the upsample scales, the slice indices) and the model's inputs and outputs stay as
    they are, so the file is a drop-in replacement with half the size.
    """
    out = onnx.ModelProto()
    out.CopyFrom(model)
    g = out.graph
    casts, inits = [], []
    for init in g.initializer:
        if init.data_type == TensorProto.FLOAT and (init.name.endswith(".weight") or init.name.endswith(".bias")):
            half = numpy_helper.from_array(numpy_helper.to_array(init).astype(np.float16), init.name + FP16_SUFFIX)
            inits.append(half)
            casts.append(helper.make_node("Cast", [half.name], [init.name], name=f"{init.name}_cast",
                                          to=TensorProto.FLOAT))
        else:
            inits.append(init)
    del g.initializer[:]
    g.initializer.extend(inits)
    nodes = casts + list(g.node)
    del g.node[:]
    g.node.extend(nodes)
    onnx.checker.check_model(out)
    return out


def conv_params_from_onnx(path: str | os.PathLike[str]) -> tuple[DarknetCfg, list[ConvParams]]:
    """The cfg (from the metadata) and darknet-ordered conv parameters of an exported YOLO ONNX file.

    Batch-normalised layers get an identity batch norm around the folded kernel (module docstring).

    Raises:
        ValueError: no embedded cfg, or a conv's tensors missing.
    """
    model = onnx.load(str(path))
    meta = {p.key: p.value for p in model.metadata_props}
    if META_CFG not in meta:
        raise ValueError(f"{path} has no {META_CFG!r} metadata: not a YOLO exported by ldvrl-bench")
    cfg = DarknetCfg(meta[META_CFG], source=f"{path}[{META_CFG}]")
    tensors = {}
    for init in model.graph.initializer:
        name = init.name[:-len(FP16_SUFFIX)] if init.name.endswith(FP16_SUFFIX) else init.name
        tensors[name] = numpy_helper.to_array(init).astype(np.float32)
    params = []
    for spec in cfg.convs:
        base = f"layer{spec.index:03d}_conv"
        if f"{base}.weight" not in tensors or f"{base}.bias" not in tensors:
            raise ValueError(f"{path}: no kernel/bias for conv layer {spec.index} ({base}.weight)")
        w, b = tensors[f"{base}.weight"], tensors[f"{base}.bias"]
        if spec.batch_normalize:
            ones = np.ones(spec.filters, dtype=np.float32)
            params.append(ConvParams(b, w, ones, np.zeros(spec.filters, dtype=np.float32),
                                     np.full(spec.filters, IDENTITY_BN_VAR, dtype=np.float32)))
        else:
            params.append(ConvParams(b, w))
    return cfg, params


def darknet_from_onnx(onnx_path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None) -> Path:
    """Regenerate the darknet ``.weights`` of a shipped detector ONNX file (deterministic bytes), with a sidecar.

    Args:
        onnx_path: e.g. ``weights/yolov4-tiny-target-rgb.onnx``.
        out: destination; default ``<cache>/yolo/<stem>.weights``.

    Returns:
        The ``.weights`` path (its cfg is the ``.cfg`` beside the ONNX file, identical to the embedded one).
    """
    src = Path(onnx_path)
    if not src.is_file():
        raise ValueError(f"--onnx {src} does not exist")
    cfg, params = conv_params_from_onnx(src)
    dst = Path(out) if out is not None else paths.yolo_cache_dir() / f"{src.stem}.weights"
    write_darknet_weights(dst, cfg, params)
    side = read_sidecar(src) or {}
    write_json_atomic(sidecar_path(dst), {
        "file": dst.name, "kind": "darknet-weights", "sha256": sha256_file(dst), "bytes": dst.stat().st_size,
        "cfg": portable_path(src.with_suffix(".cfg")), "from_onnx": portable_path(src),
        "from_onnx_sha256": sha256_file(src),
        "trained": side.get("trained", True), "note": "regenerated from the shipped fp16 ONNX by "
        "`ldvrl-bench darknet-detector`: float16 values widened to float32, batch norm folded"})
    return dst


def _portable(recorded: Any) -> Any:
    """A path a run's sidecar recorded, as shipped metadata records it (``portable_path``; None stays None)."""
    return portable_path(recorded) if isinstance(recorded, str) else recorded


def ship_detector(run: str | os.PathLike[str], name: str, weights_dir: str | os.PathLike[str],
                  evaluation: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write ``weights_dir/NAME.onnx`` (fp16 storage) + ``NAME.cfg`` from a finished training run.

    The sidecar ``NAME.onnx.manifest.json`` records ``"trained": true``, the dataset manifest's sha256, the
    run, and ``evaluation`` (the test mAPs, measured on this very file by the caller, then passed in a second
    call, as the file does not change). ``weights_dir/manifest.json`` gets the three files' sha256.

    Raises:
        ValueError: the run is not finished (no ``model.weights`` with a trained sidecar), or a bad name.
    """
    r, wd = Path(run), Path(weights_dir)
    if not name or "/" in name or name.startswith(".") or name.endswith((".onnx", ".cfg")):
        raise ValueError(f"--name must be a plain file stem like 'yolov4-tiny-target-rgb', got {name!r}")
    weights, cfg_path = r / "model.weights", r / "model.cfg"
    side = read_sidecar(weights) if weights.is_file() else None
    if side is None or not side.get("trained") or not cfg_path.is_file():
        raise ValueError(f"--run {r} is not a finished detector training run (needs model.cfg, model.weights and "
                         f"its trained sidecar)")
    cfg = DarknetCfg.from_file(cfg_path)
    _, params = read_darknet_weights(weights, cfg)
    meta = {META_TRAINED: "true", META_WEIGHTS_SHA: sha256_file(weights),
            META_DATASET_SHA: str(side.get("dataset_manifest_sha256"))}
    model = to_fp16_storage(build_onnx(cfg, params, dynamic_size=True, metadata=meta))
    wd.mkdir(parents=True, exist_ok=True)
    onnx_out, cfg_out = wd / f"{name}.onnx", wd / f"{name}.cfg"
    write_bytes_atomic(onnx_out, model.SerializeToString())
    with open(cfg_path, "rb") as fsrc, atomic_open(cfg_out, "wb") as fdst:
        shutil.copyfileobj(fsrc, fdst)
    record = {"file": onnx_out.name, "kind": "onnx", "sha256": sha256_file(onnx_out), "bytes": onnx_out.stat().st_size,
              "cfg": cfg_out.name, "cfg_sha256": sha256_file(cfg_out), "trained": True,
              "storage": "float16 conv kernels and biases, float32 compute and I/O",
              "input_kind": side.get("input_kind"), "dataset": _portable(side.get("dataset")),
              "dataset_manifest_sha256": side.get("dataset_manifest_sha256"), "source_run": portable_path(r),
              "source_weights_sha256": meta[META_WEIGHTS_SHA],
              "darknet_weights": f"ldvrl-bench darknet-detector --onnx {onnx_out.name} (regenerates the .weights "
                                 f"into the cache)"}
    if evaluation is not None:
        record["evaluation"] = dict(evaluation)
        if "file" in evaluation:
            record["evaluation"]["file"] = _portable(evaluation["file"])
    write_json_atomic(sidecar_path(onnx_out), record)
    update_dir_manifest(wd, [onnx_out.name, sidecar_path(onnx_out).name, cfg_out.name])
    return {"onnx": onnx_out, "cfg": cfg_out, "sidecar": sidecar_path(onnx_out)}
