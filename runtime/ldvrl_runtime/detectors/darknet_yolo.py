"""YOLO from a darknet ``.cfg`` + ``.weights`` through OpenCV DNN (``cv2.dnn.readNetFromDarknet``).

OpenCV 5 removed the darknet importer, hence the ``opencv-python-headless<5`` pin; the ONNX path
(``OnnxYoloDetector``) is the way forward and shares all pre/post-processing with this one.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ldvrl_runtime.detectors.darknet_cfg import DarknetCfg, check_weights_file
from ldvrl_runtime.detectors.model_files import regenerate_command, verify_model_file
from ldvrl_runtime.detectors.yolo import YoloDetector
from ldvrl_runtime.frames import DEFAULT_MAX_DEPTH_M

#: OpenCV DNN backends/targets by name (what the CLI and the result files use).
OPENCV_BACKENDS = {"opencv": cv2.dnn.DNN_BACKEND_OPENCV, "default": cv2.dnn.DNN_BACKEND_DEFAULT}
OPENCV_TARGETS = {"cpu": cv2.dnn.DNN_TARGET_CPU}
if hasattr(cv2.dnn, "DNN_TARGET_CPU_FP16"):
    OPENCV_TARGETS["cpu_fp16"] = cv2.dnn.DNN_TARGET_CPU_FP16


class DarknetYoloDetector(YoloDetector):
    """YOLOv4 / YOLOv4-tiny on OpenCV DNN.

    Args:
        cfg_path: the darknet ``.cfg``.
        weights_path: the ``.weights`` file; validated against the cfg (size, LFS pointer, manifest
            sha256) before OpenCV reads it.
        size: network input (width, height), multiples of 32; None = the cfg's ``[net]`` size.
        conf_threshold: minimum objectness x class probability.
        nms_threshold: NMS IoU threshold.
        target_class: the target's class id (None: any class).
        threads: OpenCV worker threads (``cv2.setNumThreads``; process-wide, so it is re-applied before
            each forward when something else changed it). None keeps OpenCV's current setting.
        backend: ``"opencv"`` (the only CPU backend of the pip wheel) or ``"default"``.
        target: ``"cpu"`` (or ``"cpu_fp16"`` where OpenCV offers it).
        winograd: OpenCV's Winograd 3x3 convolution fast path (``Net.enableWinograd``).
        max_depth_m: depth clip range for depth networks.
        pad_value: letterbox padding (None: 0.5 RGB, 1.0 depth).

    Raises:
        FileNotFoundError: cfg or weights missing (the message names the command that creates them).
        ValueError: bad size, truncated/mismatched weights, unsupported cfg, unknown backend/target.
    """

    name = "darknet-opencv"

    def __init__(self, cfg_path: str | os.PathLike[str], weights_path: str | os.PathLike[str], *,
                 size: tuple[int, int] | None = None, conf_threshold: float = 0.25,
                 nms_threshold: float = 0.45, target_class: int | None = 0, threads: int | None = None,
                 backend: str = "opencv", target: str = "cpu", winograd: bool = True,
                 max_depth_m: float = DEFAULT_MAX_DEPTH_M, pad_value: float | None = None) -> None:
        cfg = DarknetCfg.from_file(cfg_path)
        self.cfg = cfg
        layout = cfg.layout() if size is None else cfg.layout(int(size[0]), int(size[1]))
        super().__init__(layout, size=size, conf_threshold=conf_threshold, nms_threshold=nms_threshold,
                         target_class=target_class, max_depth_m=max_depth_m, pad_value=pad_value)
        if backend not in OPENCV_BACKENDS:
            raise ValueError(f"unknown OpenCV DNN backend {backend!r} (choose from {sorted(OPENCV_BACKENDS)})")
        if target not in OPENCV_TARGETS:
            raise ValueError(f"unknown OpenCV DNN target {target!r} (choose from {sorted(OPENCV_TARGETS)})")
        if threads is not None and (not isinstance(threads, int) or threads < 1):
            raise ValueError(f"threads must be an integer >= 1 (or None), got {threads!r}")
        self.weights_path = Path(weights_path)
        self.weights_header = check_weights_file(self.weights_path, cfg)
        hint = regenerate_command("weights", cfg=cfg.path, path=self.weights_path)
        self.weights_check = verify_model_file(self.weights_path, hint)
        cfg_path = Path(cfg_path)
        self.cfg_check = verify_model_file(cfg_path, regenerate_command("cfgs", folder=cfg_path.parent))
        self.threads = threads
        if threads is not None:
            cv2.setNumThreads(threads)
        self.backend, self.target, self.winograd = backend, target, bool(winograd)
        # Read from memory: OpenCV sees exactly the bytes validated above, with [net] set to our size.
        cfg_bytes = np.frombuffer(cfg.with_size(self.net_w, self.net_h).encode("utf-8"), dtype=np.uint8)
        weights_bytes = np.fromfile(self.weights_path, dtype=np.uint8)
        try:
            self.net = cv2.dnn.readNetFromDarknet(cfg_bytes, weights_bytes)
        except cv2.error as exc:
            raise ValueError(f"OpenCV could not load {cfg.path} with {self.weights_path}: "
                             f"{str(exc).strip().splitlines()[-1]}") from None
        self.net.setPreferableBackend(OPENCV_BACKENDS[backend])
        self.net.setPreferableTarget(OPENCV_TARGETS[target])
        if hasattr(self.net, "enableWinograd"):
            self.net.enableWinograd(self.winograd)
        self.output_names = [self._layer_output_name(h.input_index) for h in cfg.yolo_heads]

    def _layer_output_name(self, darknet_index: int) -> str:
        """OpenCV's name for the output of darknet layer ``darknet_index``.

        OpenCV splits a darknet conv into ``conv_i`` [+ ``bn_i``] [+ an activation], and (in 4.x) names
        the activation with the *next* index (``conv_0, bn_0, leaky_1``), so a plain "last name ending
        in ``_i``" can pick the previous layer's activation. The head convs (linear) and the ``[yolo]``
        layers are looked up by their exact names first.
        """
        all_names = list(self.net.getLayerNames())
        sec = self.cfg.layers[darknet_index]
        exact = None
        if sec.type == "convolutional" and sec.get_str("activation", "logistic") == "linear":
            exact = f"bn_{darknet_index}" if sec.get_int("batch_normalize", 0) else f"conv_{darknet_index}"
        elif sec.type == "yolo":
            exact = f"yolo_{darknet_index}"
        if exact is not None and exact in all_names:
            return exact
        suffix = f"_{darknet_index}"
        names = [n for n in all_names if n.endswith(suffix) and n[: -len(suffix)].isalpha()]
        if not names:
            raise ValueError(f"OpenCV net has no layer for darknet layer {darknet_index}")
        return names[-1]

    def _forward(self, blob: np.ndarray) -> list[np.ndarray]:
        if self.threads is not None and cv2.getNumThreads() != self.threads:
            cv2.setNumThreads(self.threads)
        self.net.setInput(blob)
        return list(self.net.forward(self.output_names))

    def backend_info(self) -> dict[str, Any]:
        return {"backend": "opencv", "opencv_version": cv2.__version__, "dnn_backend": self.backend,
                "dnn_target": self.target, "threads": self.threads if self.threads is not None
                else cv2.getNumThreads(), "winograd": self.winograd, "weights": str(self.weights_path),
                "weights_sha256": self.weights_check["sha256"], "trained": self.weights_check["trained"]}
