"""THE detector registry: each detector by name, the frames it reads, its backends and how to build it.

``ldvrl-bench detect``, the pipeline benchmark and ``ldvrl-run --detector`` all build their detectors
here, so adding a detector (an Ultralytics ONNX YOLO, say) is one ``register`` call, and every command
lists and validates the same names.

Usage::

    from ldvrl_runtime.detectors.registry import DetectorOptions, build_detector, get_detector

    det = build_detector("seg", DetectorOptions(target_id=3))
    det = build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb", backend="ort", threads=1))
    get_detector("yolov4-tiny").frame_kind(DetectorOptions(input_kind="rgb"))  # -> "rgb"

YOLO model files: by default the shipped cfg (``paths.weights_dir()``) and the seeded weights / ONNX export
that the toolkit generates into the cache (``ldvrl-bench weights ensure``, under ``paths.yolo_cache_dir()``);
``DetectorOptions.onnx`` / ``cfg`` / ``weights`` name other files. The runtime never generates weights itself
(that needs the toolkit); a missing file is a FileNotFoundError naming the command that makes it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ldvrl_runtime import paths
from ldvrl_runtime.detectors.base import Detector, InputKind
from ldvrl_runtime.detectors.model_files import regenerate_command
from ldvrl_runtime.detectors.segmask import SegMaskDetector
from ldvrl_runtime.frames import INPUT_KINDS

#: YOLO backends: ONNX Runtime on the exported graph (the faster one here), OpenCV DNN on the darknet files.
YOLO_BACKENDS = ("ort", "opencv")
#: Class counts of the shipped cfgs.
SHIPPED_CLASSES = (1, 80)


def shipped_cfg_name(arch: str, classes: int, input_kind: str) -> str:
    """File name of a shipped cfg, e.g. ``yolov4-tiny-1cls-depth.cfg`` (THE naming rule of ``weights/``)."""
    if input_kind not in INPUT_KINDS:
        raise ValueError(f"input_kind must be one of {INPUT_KINDS}, got {input_kind!r}")
    return f"{arch}-{classes}cls-{input_kind}.cfg"


def generated_model_paths(cfg_path: str | Path, seed: int, folder: str | Path | None = None) -> tuple[Path, Path]:
    """Where the seeded weights and the ONNX export of a cfg are generated: ``<folder>/<cfg stem>.seed<N>.*``.

    Args:
        cfg_path: the cfg.
        seed: the weights seed.
        folder: the generated-files folder (default ``paths.yolo_cache_dir()``).

    Returns:
        (weights path, ONNX path).
    """
    d = Path(folder) if folder is not None else paths.yolo_cache_dir()
    stem = f"{Path(cfg_path).stem}.seed{seed}"
    return d / f"{stem}.weights", d / f"{stem}.onnx"


@dataclass(frozen=True)
class DetectorOptions:
    """Everything a registered constructor may use; each detector reads the fields it needs.

    Attributes:
        input_kind: the frame kind a YOLO network reads, ``"depth"`` or ``"rgb"`` (seg ignores it: it
            always reads the segmentation mask).
        backend: one of the detector's ``backends`` (None: its first, the fastest here).
        size: network input (width, height), a multiple of 32 (YOLO).
        threads: intra-op threads (ORT) / ``cv2.setNumThreads`` (OpenCV).
        classes: 1 or 80: which shipped cfg (YOLO, when ``cfg`` is None).
        seed: seed of the generated (untrained) weights (YOLO, when ``weights`` / ``onnx`` is None).
        conf_threshold: minimum objectness x class probability (YOLO).
        target_id: the target's id in a segmentation mask (seg).
        onnx: an ONNX model instead of the generated export (YOLO, ``backend="ort"``).
        cfg: a darknet cfg instead of the shipped one (YOLO).
        weights: darknet weights for ``cfg`` instead of the generated ones (YOLO, ``backend="opencv"``).
        graph_optimization_level: ORT graph optimisation level.
        allow_spinning: ORT worker threads spin while idle.
        winograd: OpenCV DNN Winograd convolutions.
    """

    input_kind: str = "depth"
    backend: str | None = None
    size: tuple[int, int] = (128, 96)
    threads: int = 1
    classes: int = 1
    seed: int = 0
    conf_threshold: float = 0.25
    target_id: int | None = None
    onnx: str | None = None
    cfg: str | None = None
    weights: str | None = None
    graph_optimization_level: str = "all"
    allow_spinning: bool = False
    winograd: bool = True


@dataclass(frozen=True)
class DetectorEntry:
    """One registered detector.

    Attributes:
        name: the name commands accept (``--method`` / ``--detector``).
        input_kinds: the frame kinds it can read (``InputKind`` values); the first is the default.
        backends: the backends it runs on; the first is the default.
        build: constructor from options (options already validated against the two lists above).
        summary: one line for ``--help`` texts and listings.
    """

    name: str
    input_kinds: tuple[str, ...]
    backends: tuple[str, ...]
    build: Callable[[DetectorOptions], Detector]
    summary: str

    def frame_kind(self, options: DetectorOptions) -> str:
        """The frame kind this detector will read with ``options`` (what the caller must feed it)."""
        if len(self.input_kinds) == 1:
            return self.input_kinds[0]
        if options.input_kind not in self.input_kinds:
            raise ValueError(f"detector {self.name!r} reads {' or '.join(self.input_kinds)} frames, "
                             f"got input {options.input_kind!r}")
        return options.input_kind

    def backend(self, options: DetectorOptions) -> str:
        """The backend ``options`` selects (the default when None)."""
        if options.backend is None:
            return self.backends[0]
        if options.backend not in self.backends:
            raise ValueError(f"detector {self.name!r} runs on backend {' or '.join(self.backends)}, "
                             f"got {options.backend!r}")
        return options.backend


_REGISTRY: dict[str, DetectorEntry] = {}


def register(entry: DetectorEntry) -> DetectorEntry:
    """Add a detector to the registry (a name can be registered once).

    Raises:
        ValueError: the name is taken, or an input kind is not a frame kind.
    """
    if entry.name in _REGISTRY:
        raise ValueError(f"detector {entry.name!r} is already registered")
    valid = {k.value for k in InputKind}
    if not entry.input_kinds or not set(entry.input_kinds) <= valid or not entry.backends:
        raise ValueError(f"detector {entry.name!r}: input_kinds must be non-empty, from {sorted(valid)}, and "
                         f"backends non-empty; got {entry.input_kinds}, {entry.backends}")
    _REGISTRY[entry.name] = entry
    return entry


def detector_names() -> tuple[str, ...]:
    """Registered names, in registration order."""
    return tuple(_REGISTRY)


def get_detector(name: str) -> DetectorEntry:
    """The entry registered as ``name``.

    Raises:
        ValueError: no such detector (the message lists the registered ones).
    """
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown detector {name!r}; choose from {', '.join(_REGISTRY)}") from None


def build_detector(name: str, options: DetectorOptions | None = None) -> Detector:
    """Build the detector registered as ``name``.

    Args:
        name: a registered name (``detector_names()``).
        options: its options (default ``DetectorOptions()``).

    Returns:
        A ready detector; its ``input_kind`` is ``get_detector(name).frame_kind(options)``.

    Raises:
        ValueError: unknown name, input kind or backend, or a bad option value.
        FileNotFoundError: a model file is missing (the message names the command that creates it).
    """
    entry = get_detector(name)
    opts = options or DetectorOptions()
    entry.frame_kind(opts)
    entry.backend(opts)
    return entry.build(opts)


# ---------------------------------------------------------------------- the built-in detectors
def _build_seg(options: DetectorOptions) -> Detector:
    if options.target_id is None:
        raise ValueError("the seg detector needs the target's id in the segmentation mask (target_id)")
    return SegMaskDetector(target_id=int(options.target_id))


def _yolo_builder(arch: str) -> Callable[[DetectorOptions], Detector]:
    def build(options: DetectorOptions) -> Detector:
        if options.cfg is None and options.classes not in SHIPPED_CLASSES:
            raise ValueError(f"classes must be one of {SHIPPED_CLASSES} (the shipped cfgs), got {options.classes!r}")
        cfg = Path(options.cfg) if options.cfg is not None else (
            paths.weights_dir() / shipped_cfg_name(arch, options.classes, options.input_kind))
        weights, onnx = generated_model_paths(cfg, options.seed)
        ensure = (f"ldvrl-bench weights ensure --arch {arch} --classes {options.classes} --input "
                  f"{options.input_kind} --seed {options.seed}")
        if options.backend == "opencv":
            from ldvrl_runtime.detectors.darknet_yolo import DarknetYoloDetector

            wpath = Path(options.weights) if options.weights is not None else weights
            if options.weights is None and not wpath.is_file():
                make = ensure if options.cfg is None else regenerate_command("weights", cfg=cfg, path=wpath)
                raise FileNotFoundError(f"generated {arch} weights not found: {wpath}; create them with `{make}`")
            return DarknetYoloDetector(cfg, wpath, size=options.size, threads=options.threads,
                                       winograd=options.winograd, conf_threshold=options.conf_threshold)
        from ldvrl_runtime.detectors.onnx_yolo import OnnxYoloDetector

        opath = Path(options.onnx) if options.onnx is not None else onnx
        if options.onnx is None and not opath.is_file():
            make = ensure if options.cfg is None else regenerate_command("onnx", path=opath)
            raise FileNotFoundError(f"generated {arch} ONNX model not found: {opath}; create it with `{make}`")
        return OnnxYoloDetector(opath, size=options.size, intra_op_threads=options.threads,
                                graph_optimization_level=options.graph_optimization_level,
                                allow_spinning=options.allow_spinning, conf_threshold=options.conf_threshold)

    return build


register(DetectorEntry("seg", (InputKind.SEGMENTATION.value,), ("numpy",), _build_seg,
                       "box of the target's pixels in the segmentation mask (the paper's proposed detector)"))
register(DetectorEntry("yolov4-tiny", INPUT_KINDS, YOLO_BACKENDS, _yolo_builder("yolov4-tiny"),
                       "YOLOv4-tiny on depth or RGB frames (seeded, untrained weights unless given)"))
register(DetectorEntry("yolov4", INPUT_KINDS, YOLO_BACKENDS, _yolo_builder("yolov4"),
                       "YOLOv4 on depth or RGB frames (seeded, untrained weights unless given)"))
