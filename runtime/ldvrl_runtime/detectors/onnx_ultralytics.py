"""An Ultralytics YOLO (YOLO11n, YOLOv8n) exported to ONNX, run by ONNX Runtime.

The sibling of ``OnnxYoloDetector``: the same ``Detector`` interface, the same letterbox and input
normalisation (``YoloDetector.preprocess``, i.e. ``ldvrl_runtime.detectors.yolo.letterbox``), the same NMS
(``ldvrl_runtime.detectors.yolo.nms``) and the same box mapping back to frame pixels. Only the decode differs,
because Ultralytics' detection head is anchor-free and its ONNX export already decodes it:

* one output, ``(1, 4 + classes, N)`` float32: rows 0-3 are the box centre and size ``(cx, cy, w, h)`` in
  network-input pixels, rows 4.. the class scores (sigmoid applied; no objectness); ``N`` = one column per
  grid cell of the stride-8, -16 and -32 heads (252 at 128x96: 16x12 + 8x6 + 4x3).
* score = the target class's score (or each box's best class when ``target_class`` is None).

What the export saw in training is what this feeds: Ultralytics letterboxes centred (its ``LetterBox``: scale
to fit, ``cv2.INTER_LINEAR``, pad split ``round(d - 0.1)`` / ``round(d + 0.1)``, which is the runtime's
``(net - new) // 2`` for every whole or half-pixel ``d``) with grey 114 (``ULTRALYTICS_PAD_VALUE`` = 114 / 255,
not darknet's 0.5), RGB / 255. Its validation runs rectangular batches (``rect=True``): a 128x72 frame at
``imgsz=128`` is validated at 128x96, exactly the runtime's default size.

The ONNX file is recognised by its metadata (Ultralytics' exporter writes ``task``, ``names``, ``stride``,
``imgsz``); ``ldvrl-bench train-detector --arch yolo11n`` adds ``ldvrl.arch``, ``ldvrl.trained`` and the
dataset manifest's sha256. Neither Ultralytics nor torch is needed here: numpy, OpenCV, ONNX Runtime.
"""

from __future__ import annotations

import ast
import os
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from ldvrl_runtime.detectors.archs import ULTRALYTICS_ARCHS
from ldvrl_runtime.detectors.base import Detection
from ldvrl_runtime.detectors.onnx_yolo import has_fixed_size, input_size, open_detector_session
from ldvrl_runtime.detectors.yolo import YoloDetector, nms
from ldvrl_runtime.detectors.yolo_layout import YoloLayout
from ldvrl_runtime.frames import DEFAULT_MAX_DEPTH_M
from ldvrl_runtime.ort_session import open_session, session_options

__all__ = ["META_ARCH", "META_DATASET_SHA", "META_TRAINED", "ULTRALYTICS_ARCHS", "OnnxUltralyticsDetector",
           "is_ultralytics_metadata", "onnx_metadata", "ultralytics_class_names"]

#: Ultralytics' letterbox fill (114 of 255 in every channel), in the runtime's normalised units.
ULTRALYTICS_PAD_VALUE = 114.0 / 255.0
#: Ultralytics' default NMS IoU (``iou=0.7`` in predict and val): what its own mAP is measured with.
ULTRALYTICS_NMS_IOU = 0.7
#: The strides of the three detection heads (P3, P4, P5) of YOLOv8 / YOLO11.
ULTRALYTICS_STRIDES = (8, 16, 32)
#: Metadata keys written by ``ldvrl_bench.yolo.ultralytics_train`` beside Ultralytics' own.
META_ARCH = "ldvrl.arch"
META_TRAINED = "ldvrl.trained"
META_DATASET_SHA = "ldvrl.dataset_manifest_sha256"
#: How to make such a file (quoted in errors).
MAKE_COMMAND = "ldvrl-bench train-detector --arch yolo11n --data DIR --out runs/NAME (needs the ultralytics extra)"


def is_ultralytics_metadata(meta: dict[str, str]) -> bool:
    """Whether an ONNX file's custom metadata is an Ultralytics detection export's (``task`` detect, ``names``)."""
    return meta.get("task") == "detect" and "names" in meta


def ultralytics_class_names(meta: dict[str, str], source: str) -> list[str]:
    """The class names of an Ultralytics export, from its ``names`` metadata (``"{0: 'target'}"``).

    Raises:
        ValueError: the entry is missing or not a dict of consecutive class ids from 0.
    """
    try:
        names = ast.literal_eval(meta["names"])  # a Python literal, never code: literal_eval only
    except (KeyError, ValueError, SyntaxError):
        raise ValueError(f"{source}: no readable 'names' metadata: not an Ultralytics detection export "
                         f"({MAKE_COMMAND})") from None
    if not isinstance(names, dict) or sorted(names) != list(range(len(names))) or not names:
        raise ValueError(f"{source}: 'names' metadata must map class ids 0..N-1 to names, got {meta['names']!r}")
    return [str(names[i]) for i in range(len(names))]


def onnx_metadata(path: str | os.PathLike[str]) -> dict[str, str]:
    """The custom metadata of an ONNX file (opened by ONNX Runtime, one thread, no optimisation).

    Raises:
        ValueError: ORT cannot load the file.
    """
    session = open_session(path, session_options(graph_optimization_level="disable"))
    return dict(session.get_modelmeta().custom_metadata_map)


class OnnxUltralyticsDetector(YoloDetector):
    """YOLO11 / YOLOv8 (Ultralytics' ONNX export, anchor-free) on ONNX Runtime (CPU execution provider).

    ``layout`` holds the three heads' strides and the class count (what the size check, the class check of
    ``eval-detector`` and ``describe`` read); the heads are anchor-free, so their anchors are 1x1 placeholders
    that nothing reads (the export decodes the boxes itself).

    Args:
        onnx_path: an Ultralytics ``.onnx`` detection export (``ldvrl-bench train-detector --arch yolo11n``).
        size: network input (width, height), multiples of 32. None = the model's fixed input size, or 128x96
            when its height/width are dynamic.
        conf_threshold: minimum class score of a detection.
        nms_threshold: NMS IoU threshold (Ultralytics' default 0.7).
        target_class: the target's class id (None: each box's best class).
        intra_op_threads: ORT intra-op thread count (0 = ORT's default: one per physical core).
        inter_op_threads: ORT inter-op thread count.
        graph_optimization_level: ``"disable"``, ``"basic"``, ``"extended"`` or ``"all"``.
        allow_spinning: let idle ORT worker threads spin.
        max_depth_m: depth clip range for a 1-channel (depth) network.
        pad_value: letterbox padding (None: Ultralytics' 114 / 255).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not an Ultralytics detection export, an output of the wrong shape, a bad size or option.
    """

    name = "ultralytics-onnx"

    def __init__(self, onnx_path: str | os.PathLike[str], *, size: tuple[int, int] | None = None,
                 conf_threshold: float = 0.25, nms_threshold: float = ULTRALYTICS_NMS_IOU,
                 target_class: int | None = 0, intra_op_threads: int = 0, inter_op_threads: int = 1,
                 graph_optimization_level: str = "all", allow_spinning: bool = True,
                 max_depth_m: float = DEFAULT_MAX_DEPTH_M, pad_value: float | None = None) -> None:
        p = Path(onnx_path)
        session, self.file_check = open_detector_session(
            p, MAKE_COMMAND, f"train and export one with `{MAKE_COMMAND}`", intra_op_threads=intra_op_threads,
            inter_op_threads=inter_op_threads, graph_optimization_level=graph_optimization_level,
            allow_spinning=allow_spinning)
        meta = dict(session.get_modelmeta().custom_metadata_map)
        if not is_ultralytics_metadata(meta):
            raise ValueError(f"{p} is not an Ultralytics detection export (no 'task: detect' / 'names' metadata); "
                             f"a darknet YOLO export runs as yolov4-tiny / yolov4")
        self.class_names = ultralytics_class_names(meta, str(p))
        inputs, outputs = session.get_inputs(), session.get_outputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4 or len(outputs) != 1:
            raise ValueError(f"{p}: expected one (batch, C, H, W) input and one output, got {len(inputs)} input(s) "
                             f"and {len(outputs)} output(s)")
        inp = inputs[0]
        channels = inp.shape[1]
        if not isinstance(channels, int):
            raise ValueError(f"{p}: the input's channel count is not fixed ({channels!r})")
        size = input_size(p, inp, size, "export with dynamic=True for any size") or (128, 96)
        n_classes = len(self.class_names)
        rows = outputs[0].shape[1] if len(outputs[0].shape) == 3 else None
        if isinstance(rows, int) and rows != 4 + n_classes:
            raise ValueError(f"{p}: output has {rows} rows, expected 4 + {n_classes} classes (an Ultralytics "
                             f"detection head)")
        layout = YoloLayout.from_anchors([[(1.0, 1.0)]] * len(ULTRALYTICS_STRIDES), list(ULTRALYTICS_STRIDES),
                                         n_classes, channels, (int(size[0]), int(size[1])), source=f"{p}[ultralytics]")
        super().__init__(layout, size=size, conf_threshold=conf_threshold, nms_threshold=nms_threshold,
                         target_class=target_class, max_depth_m=max_depth_m,
                         pad_value=ULTRALYTICS_PAD_VALUE if pad_value is None else pad_value)
        self.onnx_path = p
        self.session = session
        self.input_name = inp.name
        self.output_names = [outputs[0].name]
        self.fixed_size = has_fixed_size(inp)
        self.arch = meta.get(META_ARCH)
        self.intra_op_threads, self.inter_op_threads = intra_op_threads, inter_op_threads
        self.graph_optimization_level, self.allow_spinning = graph_optimization_level, bool(allow_spinning)
        self.trained = meta.get(META_TRAINED) == "true"

    def _forward(self, blob: np.ndarray) -> list[np.ndarray]:
        return self.session.run(self.output_names, {self.input_name: blob})  # type: ignore[return-value]

    def postprocess(self, outs: list[np.ndarray]) -> list[Detection]:
        """The export's ``(1, 4 + classes, N)`` output (of the last preprocessed frame) -> detections in frame
        pixels, best first: score threshold, boxes to ``(x1, y1, x2, y2)``, mapped through the letterbox,
        boxes wholly in the padding dropped, then THE nms."""
        g = self._geometry
        if g is None:
            raise ValueError("postprocess() needs a frame preprocessed first")
        nc = self.layout.classes
        if len(outs) != 1 or outs[0].ndim != 3 or outs[0].shape[0] != 1 or outs[0].shape[1] != 4 + nc:
            shapes = [tuple(o.shape) for o in outs]
            raise ValueError(f"expected one (1, {4 + nc}, N) output, got {shapes}")
        pred = outs[0][0].astype(np.float32, copy=False)  # (4 + nc, N)
        if self.target_class is None:
            score = pred[4:].max(axis=0)
        else:
            score = pred[4 + self.target_class]
        keep = np.nonzero(score >= self.conf_threshold)[0]
        if keep.size == 0:
            return []
        cx, cy, w, h = pred[0, keep], pred[1, keep], pred[2, keep], pred[3, keep]
        xyxy_net = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1).astype(np.float32)
        xyxy, s = g.to_frame(xyxy_net), score[keep]
        inside = (xyxy[:, 2] > xyxy[:, 0]) & (xyxy[:, 3] > xyxy[:, 1])
        xyxy, s = xyxy[inside], s[inside]
        order = nms(xyxy, s, self.conf_threshold, self.nms_threshold)
        return [Detection(float(xyxy[k, 0]), float(xyxy[k, 1]), float(xyxy[k, 2]), float(xyxy[k, 3]), float(s[k]))
                for k in order]

    def backend_info(self) -> dict[str, Any]:
        return {"backend": "ort", "family": "ultralytics", "arch": self.arch, "onnxruntime_version": ort.__version__,
                "intra_op_threads": self.intra_op_threads, "inter_op_threads": self.inter_op_threads,
                "threads": self.intra_op_threads, "graph_optimization_level": self.graph_optimization_level,
                "allow_spinning": self.allow_spinning, "fixed_input_size": self.fixed_size,
                "onnx": str(self.onnx_path), "onnx_sha256": self.file_check["sha256"], "trained": self.trained}
