"""What one detection benchmark row is (``DetectConfig``, ``Timing``) and how its detector is built.

The detector comes from THE registry (``ldvrl_runtime.detectors.registry``); this module only adds what
the runtime cannot do itself: generating the seeded YOLO weights and ONNX exports a row needs (into the
cache, ``ldvrl_runtime.paths.yolo_cache_dir()``) and reading the seg target's id off the frame sample.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ldvrl_bench.bench.frames_sample import FrameSample, default_sample
from ldvrl_bench.yolo.files import ModelFiles, ensure_model, export_onnx_file
from ldvrl_runtime import paths
from ldvrl_runtime.detectors.base import Detector
from ldvrl_runtime.detectors.model_files import read_sidecar, sha256_file
from ldvrl_runtime.detectors.registry import (
    SHIPPED_CLASSES,
    ULTRALYTICS_ARCHS,
    YOLO_BACKENDS,
    DetectorOptions,
    build_detector,
    detector_names,
)
from ldvrl_runtime.detectors.yolo_layout import check_net_size
from ldvrl_runtime.frames import INPUT_KINDS
from ldvrl_runtime.ort_session import GRAPH_OPT_LEVELS
from ldvrl_runtime.provenance import usable_cpus

#: The registry's detectors, in the order the comparison tables list them.
METHODS = detector_names()
#: The YOLO backends (the seg detector runs on numpy).
BACKENDS = tuple(sorted(YOLO_BACKENDS))
#: Frame kinds a YOLO row can read.
INPUTS = INPUT_KINDS


@dataclass(frozen=True)
class Timing:
    """How long to time each configuration.

    Attributes:
        warmup: untimed calls first (>= 1).
        min_runs: timed calls at least.
        min_time_s: timed seconds at least.
        max_runs: timed calls at most.
    """

    warmup: int = 10
    min_runs: int = 30
    min_time_s: float = 2.0
    max_runs: int | None = 5000


@dataclass(frozen=True)
class DetectConfig:
    """One detection benchmark configuration (what ``ldvrl-bench detect`` runs).

    Attributes:
        method: a registered detector: ``"seg"``, ``"yolov4-tiny"`` or ``"yolov4"``.
        input_kind: ``"depth"`` or ``"rgb"`` (YOLO only; seg always reads the segmentation mask).
        size: network input (width, height), multiple of 32 (YOLO only).
        backend: ``"opencv"`` or ``"ort"`` (YOLO only).
        threads: thread count (OpenCV ``setNumThreads`` / ORT ``intra_op_num_threads``).
        classes: 1 or 80: which shipped cfg (YOLO only, when ``cfg`` is not given).
        seed: seed of the generated weights.
        cfg: a cfg instead of the shipped one.
        weights: darknet weights for ``cfg`` (else seeded weights are generated).
        onnx: an ONNX model instead of exporting one (``backend="ort"``).
        graph_optimization_level: ORT graph optimisation level.
        allow_spinning: ORT worker-thread spinning.
        winograd: OpenCV Winograd convolutions.
        conf_threshold: detection threshold.
        sample: the recorded frame sample (default: the shipped one).
        frames: use only the first ``frames`` frames of the sample (None = all).
    """

    method: str = "seg"
    input_kind: str = "depth"
    size: tuple[int, int] = (128, 96)
    backend: str = "ort"
    threads: int = field(default_factory=usable_cpus)
    classes: int = 1
    seed: int = 0
    cfg: str | None = None
    weights: str | None = None
    onnx: str | None = None
    graph_optimization_level: str = "all"
    allow_spinning: bool = False
    winograd: bool = True
    conf_threshold: float = 0.25
    sample: str = field(default_factory=lambda: str(default_sample()))
    frames: int | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.input_kind not in INPUTS:
            raise ValueError(f"input must be one of {INPUTS}, got {self.input_kind!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 1:
            raise ValueError(f"threads must be an integer >= 1, got {self.threads!r}")
        if self.classes not in SHIPPED_CLASSES and self.cfg is None:
            raise ValueError(f"classes must be one of {SHIPPED_CLASSES} (the shipped cfgs), got {self.classes!r}")
        if self.weights is not None and self.cfg is None:
            raise ValueError("--weights needs --cfg (the cfg the weights belong to)")
        if self.graph_optimization_level not in GRAPH_OPT_LEVELS:
            raise ValueError(f"graph optimisation must be one of {sorted(GRAPH_OPT_LEVELS)}, "
                             f"got {self.graph_optimization_level!r}")
        if not 0.0 <= self.conf_threshold <= 1.0:
            raise ValueError(f"confidence threshold must be in [0, 1], got {self.conf_threshold!r}")
        if not self.is_yolo:  # the seg detector reads the mask: a YOLO file or setting would be silently ignored
            given = [name for name, value in (("--cfg", self.cfg), ("--weights", self.weights), ("--onnx", self.onnx))
                     if value is not None]
            if given:
                raise ValueError(f"{', '.join(given)}: YOLO-only option(s), but --method seg reads the "
                                 f"segmentation mask (use --method yolov4-tiny or yolov4)")
        if self.method in ULTRALYTICS_ARCHS:  # a trained Ultralytics ONNX on ORT: no darknet files, RGB frames
            bad = [f"{opt} {value}" for opt, value, ok in (
                ("--input", self.input_kind, self.input_kind == "rgb"), ("--backend", self.backend,
                                                                         self.backend == "ort"),
                ("--cfg", self.cfg, self.cfg is None), ("--weights", self.weights, self.weights is None)) if not ok]
            if bad:
                raise ValueError(f"{', '.join(bad)}: --method {self.method} runs an Ultralytics ONNX on ort and "
                                 f"reads rgb frames (pass --input rgb; --onnx FILE for another export)")
        check_net_size(*self.size)

    @property
    def is_yolo(self) -> bool:
        return self.method != "seg"

    @property
    def label(self) -> str:
        """Short row label, e.g. ``yolov4-tiny/rgb/ort/128x96/t2``."""
        if not self.is_yolo:
            return "seg"
        label = f"{self.method}/{self.input_kind}/{self.backend}/{self.size[0]}x{self.size[1]}/t{self.threads}"
        if self.backend == "ort" and self.graph_optimization_level != "all":
            label += f"/opt-{self.graph_optimization_level}"
        if self.backend == "ort" and self.allow_spinning:
            label += "/spin"
        if self.backend == "opencv" and not self.winograd:
            label += "/no-winograd"
        return label

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["size"] = f"{self.size[0]}x{self.size[1]}"
        return d

    def detector_options(self, files: ModelFiles | None = None, target_id: int | None = None) -> DetectorOptions:
        """The registry options of this row (with the model files it runs on, for YOLO)."""
        return DetectorOptions(
            input_kind=self.input_kind, backend=self.backend if self.is_yolo else None, size=self.size,
            threads=self.threads, classes=self.classes, seed=self.seed, conf_threshold=self.conf_threshold,
            target_id=target_id, graph_optimization_level=self.graph_optimization_level,
            allow_spinning=self.allow_spinning, winograd=self.winograd,
            cfg=None if files is None else str(files.cfg), weights=None if files is None else str(files.weights),
            onnx=None if files is None else str(files.onnx))


def model_files_for(cfg: DetectConfig, generated_dir: str | os.PathLike[str] | None = None) -> ModelFiles:
    """The cfg/weights/ONNX a YOLO config runs on, generating what is missing.

    Args:
        cfg: the benchmark configuration (a YOLO method).
        generated_dir: where generated files go (default: THE cache, ``paths.yolo_cache_dir()``).

    Returns:
        The ModelFiles (``onnx`` is only guaranteed to exist for ``backend="ort"``).
    """
    gen = Path(generated_dir) if generated_dir is not None else paths.yolo_cache_dir()
    want_onnx = cfg.backend == "ort" and cfg.onnx is None
    if cfg.weights is None:
        files = ensure_model(cfg.method, cfg.classes, cfg.input_kind, seed=cfg.seed, cfg_path=cfg.cfg, out_dir=gen,
                             onnx=want_onnx)
    else:
        weights, cfg_path = Path(cfg.weights), Path(str(cfg.cfg))
        onnx_path = gen / f"{weights.stem}.onnx"
        if want_onnx:
            # Keyed by the weights' sha256: re-export when the weights changed since the last export.
            wsha = sha256_file(weights) if weights.is_file() else None
            onnx_path = gen / f"{weights.stem}.{(wsha or 'missing')[:12]}.onnx"
            side = read_sidecar(onnx_path) if onnx_path.is_file() else None
            if side is None or side.get("weights_sha256") != wsha:
                export_onnx_file(cfg_path, weights, onnx_path, dynamic_size=True)  # raises on missing weights
        files = ModelFiles(cfg_path, weights, onnx_path)
    if cfg.onnx is not None:
        files = replace(files, onnx=Path(cfg.onnx))
    return files


def sample_target_id(sample: FrameSample) -> int:
    """The one target id of a sample (what the seg detector looks for)."""
    ids = np.unique(sample.target_ids)
    if ids.size != 1:
        raise ValueError(f"the sample has several target ids {ids.tolist()}; the seg benchmark needs one")
    return int(ids[0])


def build_row_detector(cfg: DetectConfig, sample: FrameSample | None = None,
                       generated_dir: str | os.PathLike[str] | None = None) -> Detector:
    """The detector a configuration describes, through the registry.

    Args:
        cfg: the configuration.
        sample: the frames (seg needs the target id from it).
        generated_dir: where generated model files go.

    Returns:
        A ready detector.
    """
    if not cfg.is_yolo:
        if sample is None:
            raise ValueError("the seg detector needs the sample (for the target id)")
        return build_detector(cfg.method, cfg.detector_options(target_id=sample_target_id(sample)))
    if cfg.method in ULTRALYTICS_ARCHS:  # the shipped trained export (or --onnx): nothing to generate
        return build_detector(cfg.method, replace(cfg.detector_options(), onnx=cfg.onnx))
    return build_detector(cfg.method, cfg.detector_options(files=model_files_for(cfg, generated_dir)))
