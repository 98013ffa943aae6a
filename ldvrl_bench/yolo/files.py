"""Generated model files: seeded weights and ONNX exports, each with its sidecar manifest.

Shipped (``ldvrl_runtime.paths.weights_dir()``): the cfgs and ``weights/manifest.json``. Generated on demand
into THE cache (``ldvrl_runtime.paths.yolo_cache_dir()``: ``$LDVRL_CACHE_DIR/yolo``, by default
``~/.cache/ldvrl-bench/yolo``), never into the source tree: seeded weights (YOLOv4's are ~250 MB) and their
ONNX exports. The benchmarks call ``ensure_model`` which reuses a file when its sidecar says it was made
from the same cfg (by sha256) and seed, and regenerates it otherwise.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ldvrl_bench.yolo.onnx_export import OPSET, export_onnx
from ldvrl_bench.yolo.weights_io import DEFAULT_VERSION, init_params, write_darknet_weights
from ldvrl_runtime import paths
from ldvrl_runtime.detectors.darknet_cfg import DarknetCfg
from ldvrl_runtime.detectors.model_files import read_sidecar, sha256_file, sidecar_path
from ldvrl_runtime.detectors.registry import generated_model_paths, shipped_cfg_name
from ldvrl_runtime.fileio import write_json_atomic
from ldvrl_runtime.paths import portable_path

INIT_SCHEME = "ldvrl_bench.yolo.weights_io.init_params v1 (He kernels, zero-init residual BN, small heads)"


def _write_sidecar(out: Path, kind: str, cfg_path: str | os.PathLike[str], fields: dict[str, Any]) -> None:
    """``<out>.manifest.json``: what every generated file records (name, kind, sha256, size, its cfg), then
    ``fields``."""
    manifest = {"file": out.name, "kind": kind, "sha256": sha256_file(out), "bytes": out.stat().st_size,
                "cfg": portable_path(cfg_path), "cfg_sha256": sha256_file(cfg_path), **fields}
    write_json_atomic(sidecar_path(out), manifest)


def init_weights_file(cfg_path: str | os.PathLike[str], seed: int, out_path: str | os.PathLike[str]) -> Path:
    """Write seeded, untrained darknet weights for a cfg, plus the sidecar manifest.

    Args:
        cfg_path: the ``.cfg``.
        seed: RNG seed (same seed -> same bytes).
        out_path: destination ``.weights``.

    Returns:
        The weights path (the sidecar is ``<path>.manifest.json``).
    """
    cfg = DarknetCfg.from_file(cfg_path)
    out = write_darknet_weights(out_path, cfg, init_params(cfg, seed))
    _write_sidecar(out, "darknet-weights", cfg_path, {
        "param_count": cfg.param_count,
        "header_version": ".".join(str(v) for v in DEFAULT_VERSION),
        "seed": int(seed),
        "trained": False,
        "init": INIT_SCHEME,
        "note": "Seeded random weights for latency and parity work. NOT a trained detector: its boxes "
                "mean nothing.",
    })
    return out


def export_onnx_file(cfg_path: str | os.PathLike[str], weights_path: str | os.PathLike[str],
                     out_path: str | os.PathLike[str], *, size: tuple[int, int] | None = None,
                     dynamic_size: bool = False) -> Path:
    """Export to ONNX and write the sidecar (carrying over ``trained`` and ``seed`` from the weights').

    Args:
        cfg_path: the ``.cfg``.
        weights_path: the ``.weights``.
        out_path: destination ``.onnx``.
        size: fixed input (width, height); None = the cfg's.
        dynamic_size: symbolic height/width.

    Returns:
        The ONNX path.
    """
    src = read_sidecar(weights_path) or {}
    wsha = sha256_file(weights_path) if Path(weights_path).is_file() else None
    if src.get("sha256") not in (None, wsha):
        raise ValueError(f"{weights_path}: sha256 does not match its sidecar manifest; regenerate the weights")
    trained = src.get("trained")
    out = export_onnx(cfg_path, weights_path, out_path, size=size, dynamic_size=dynamic_size, trained=trained,
                      weights_sha256=wsha)
    _write_sidecar(out, "onnx", cfg_path, {
        "weights": portable_path(weights_path),
        "weights_sha256": wsha,
        "opset": OPSET,
        "input_size": "dynamic" if dynamic_size else "x".join(str(v) for v in (size or ())) or "cfg",
        "seed": src.get("seed"),
        "trained": trained,
    })
    return out


@dataclass(frozen=True)
class ModelFiles:
    """The files of one generated model.

    Attributes:
        cfg: the cfg.
        weights: seeded darknet weights.
        onnx: its ONNX export (dynamic input size).
    """

    cfg: Path
    weights: Path
    onnx: Path


def _fresh(path: Path, cfg_sha: str, seed: int) -> bool:
    if not path.is_file():
        return False
    try:
        side = read_sidecar(path)
    except ValueError:
        return False
    if not side or side.get("cfg_sha256") != cfg_sha or side.get("seed") != seed:
        return False
    # Size only: the sha256 is checked by the detectors when they load the file (no double hashing).
    return side.get("bytes") == path.stat().st_size


def ensure_model(arch: str, classes: int, input_kind: str, *, seed: int = 0,
                 cfg_path: str | os.PathLike[str] | None = None, out_dir: str | os.PathLike[str] | None = None,
                 onnx: bool = True) -> ModelFiles:
    """Seeded weights (and ONNX) for a shipped cfg, generated when missing or stale.

    Args:
        arch: ``"yolov4-tiny"`` or ``"yolov4"`` (ignored when ``cfg_path`` is given).
        classes: 1 or 80 (ignored when ``cfg_path`` is given).
        input_kind: ``"depth"`` or ``"rgb"`` (ignored when ``cfg_path`` is given).
        seed: weights seed.
        cfg_path: use this cfg instead of a shipped one.
        out_dir: where to put generated files (default ``ldvrl_runtime.paths.yolo_cache_dir()``).
        onnx: also export the ONNX model (dynamic input size).

    Returns:
        The ModelFiles.
    """
    cfg = Path(cfg_path) if cfg_path is not None else paths.weights_dir() / shipped_cfg_name(arch, classes, input_kind)
    if not cfg.is_file():
        DarknetCfg.from_file(cfg)  # raises the FileNotFoundError naming the command
    weights, onnx_path = generated_model_paths(cfg, seed, None if out_dir is None else Path(out_dir))
    cfg_sha = sha256_file(cfg)
    if not _fresh(weights, cfg_sha, seed):
        init_weights_file(cfg, seed, weights)
    if onnx and not _fresh(onnx_path, cfg_sha, seed):
        export_onnx_file(cfg, weights, onnx_path, dynamic_size=True)
    return ModelFiles(cfg, weights, onnx_path)
