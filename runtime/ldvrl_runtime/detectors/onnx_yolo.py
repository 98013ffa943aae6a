"""YOLO exported to ONNX (``ldvrl-bench weights export-onnx``), run by ONNX Runtime.

The ONNX file carries its darknet cfg in its metadata (``ldvrl.darknet_cfg``), so the detector needs
nothing but the ``.onnx`` file to know the heads (anchors, masks, classes) and decode them with the
same code as the OpenCV path. The graph's outputs are the raw head convolutions, in cfg order.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from ldvrl_runtime.detectors.darknet_cfg import DarknetCfg
from ldvrl_runtime.detectors.model_files import check_not_pointer, regenerate_command, verify_model_file
from ldvrl_runtime.detectors.yolo import YoloDetector
from ldvrl_runtime.frames import DEFAULT_MAX_DEPTH_M
from ldvrl_runtime.ort_session import open_session, session_options

#: Metadata keys written by the exporter.
META_CFG = "ldvrl.darknet_cfg"
META_TRAINED = "ldvrl.trained"
META_WEIGHTS_SHA = "ldvrl.weights_sha256"


def open_detector_session(p: Path, hint: str, remedy: str, *, intra_op_threads: int, inter_op_threads: int,
                          graph_optimization_level: str, allow_spinning: bool) -> tuple[ort.InferenceSession, Any]:
    """THE opening of a detector's ONNX file: the pointer check, a missing file named with ``remedy``, the
    sha256 / manifest check (``verify_model_file``), then the session. Returns (session, the file check)."""
    check_not_pointer(p, "an ONNX model", hint)
    if not p.is_file():
        raise FileNotFoundError(f"ONNX model not found: {p}; {remedy}")
    opts = session_options(intra_op_threads=intra_op_threads, inter_op_threads=inter_op_threads,
                           graph_optimization_level=graph_optimization_level, allow_spinning=allow_spinning)
    file_check = verify_model_file(p, hint)
    return open_session(p, opts), file_check


def has_fixed_size(inp: Any) -> bool:
    """Whether an ONNX input's height and width are fixed numbers (not dynamic axes)."""
    return isinstance(inp.shape[2], int) and isinstance(inp.shape[3], int)


def input_size(p: Path, inp: Any, size: tuple[int, int] | None, remedy: str) -> tuple[int, int] | None:
    """The network input size: ``size`` if given (refused when the export fixes another), else the export's
    fixed size, else None (the caller's default)."""
    fixed_h, fixed_w = inp.shape[2], inp.shape[3]
    if not has_fixed_size(inp):
        return size
    if size is None:
        return int(fixed_w), int(fixed_h)
    if (int(size[0]), int(size[1])) != (fixed_w, fixed_h):
        raise ValueError(f"{p} has a fixed input size {fixed_w}x{fixed_h}; requested {size[0]}x{size[1]} ({remedy})")
    return size


class OnnxYoloDetector(YoloDetector):
    """YOLOv4 / YOLOv4-tiny on ONNX Runtime (CPU execution provider).

    Args:
        onnx_path: the ``.onnx`` file written by ``ldvrl-bench weights export-onnx``.
        size: network input (width, height), multiples of 32. None = the model's fixed input size, or
            the cfg's ``[net]`` size when the model's height/width are dynamic.
        conf_threshold: minimum objectness x class probability.
        nms_threshold: NMS IoU threshold.
        target_class: the target's class id (None: any class).
        intra_op_threads: ORT intra-op thread count (0 = ORT's default: one per physical core).
        inter_op_threads: ORT inter-op thread count (only used by the parallel executor).
        graph_optimization_level: ``"disable"``, ``"basic"``, ``"extended"`` or ``"all"``.
        allow_spinning: let idle ORT worker threads spin (lower latency, burns CPU between calls).
        max_depth_m: depth clip range for depth networks.
        pad_value: letterbox padding (None: 0.5 RGB, 1.0 depth).

    Raises:
        FileNotFoundError: no such file (the message names the export command).
        ValueError: not an ONNX model exported by ldvrl-bench, bad size or option.
    """

    name = "yolo-onnx"

    def __init__(self, onnx_path: str | os.PathLike[str], *, size: tuple[int, int] | None = None,
                 conf_threshold: float = 0.25, nms_threshold: float = 0.45, target_class: int | None = 0,
                 intra_op_threads: int = 0, inter_op_threads: int = 1, graph_optimization_level: str = "all",
                 allow_spinning: bool = True, max_depth_m: float = DEFAULT_MAX_DEPTH_M,
                 pad_value: float | None = None) -> None:
        p = Path(onnx_path)
        hint = regenerate_command("onnx", path=p)
        session, self.file_check = open_detector_session(
            p, hint, f"export it with `{hint}`", intra_op_threads=intra_op_threads, inter_op_threads=inter_op_threads,
            graph_optimization_level=graph_optimization_level, allow_spinning=allow_spinning)
        meta = session.get_modelmeta().custom_metadata_map
        if META_CFG not in meta:
            raise ValueError(f"{p} has no {META_CFG!r} metadata: it was not exported by ldvrl-bench "
                             f"(`{hint}`)")
        cfg = DarknetCfg(meta[META_CFG], source=f"{p}[{META_CFG}]")
        inp = session.get_inputs()[0]
        size = input_size(p, inp, size, "export with --dynamic-size for any size")
        self.cfg = cfg
        layout = cfg.layout() if size is None else cfg.layout(int(size[0]), int(size[1]))
        super().__init__(layout, size=size, conf_threshold=conf_threshold, nms_threshold=nms_threshold,
                         target_class=target_class, max_depth_m=max_depth_m, pad_value=pad_value)
        if inp.shape[1] != cfg.channels:
            raise ValueError(f"{p}: input has {inp.shape[1]} channels but its cfg says {cfg.channels}")
        self.onnx_path = p
        self.session = session
        self.input_name = inp.name
        self.output_names = [o.name for o in session.get_outputs()]
        if len(self.output_names) != len(cfg.yolo_heads):
            raise ValueError(f"{p}: {len(self.output_names)} outputs for {len(cfg.yolo_heads)} YOLO heads")
        self.fixed_size = has_fixed_size(inp)
        self.intra_op_threads, self.inter_op_threads = intra_op_threads, inter_op_threads
        self.graph_optimization_level, self.allow_spinning = graph_optimization_level, bool(allow_spinning)
        self.trained = meta.get(META_TRAINED) == "true"

    def _forward(self, blob: np.ndarray) -> list[np.ndarray]:
        return self.session.run(self.output_names, {self.input_name: blob})  # type: ignore[return-value]

    def backend_info(self) -> dict[str, Any]:
        return {"backend": "ort", "onnxruntime_version": ort.__version__,
                "intra_op_threads": self.intra_op_threads, "inter_op_threads": self.inter_op_threads,
                "threads": self.intra_op_threads, "graph_optimization_level": self.graph_optimization_level,
                "allow_spinning": self.allow_spinning, "fixed_input_size": self.fixed_size,
                "onnx": str(self.onnx_path), "onnx_sha256": self.file_check["sha256"], "trained": self.trained}
