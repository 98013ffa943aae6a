"""THE detector registry: each detector by name, the frames it reads, its backends and how to build it.

``ldvrl-bench detect``, the pipeline benchmark and ``ldvrl-run --detector`` all build their detectors
here, so adding a detector (an Ultralytics ONNX YOLO, say) is one ``register`` call, and every command
lists and validates the same names.

Usage::

    from ldvrl_runtime.detectors.registry import DetectorOptions, build_detector, get_detector

    det = build_detector("seg", DetectorOptions(target_id=3))
    det = build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb", backend="ort", threads=1))
    get_detector("yolov4-tiny").frame_kind(DetectorOptions(input_kind="rgb"))  # -> "rgb"

YOLO model files, in order of preference (``yolo_files`` says which one a build uses, ``model_summary`` prints it):

1. ``DetectorOptions.onnx`` / ``cfg`` / ``weights``: the files given ("given").
2. With ``seed=None`` (the default) and 1 class: the shipped TRAINED model of that architecture and input kind,
   when ``paths.weights_dir()`` holds one ("trained": a file whose sidecar or ``manifest.json`` entry says
   ``"trained": true``; ``trained_models`` lists them). A detector that flies must see the target.
3. Otherwise the shipped cfg and the seeded, untrained weights / ONNX export that the toolkit generates into
   the cache (``ldvrl-bench weights ensure``, under ``paths.yolo_cache_dir()``): "seeded", seed 0 unless
   ``seed`` says otherwise. They are for timing (Figs. 13-14): same network, same cost, boxes meaningless.
   An explicit ``seed`` always picks these (the benchmarks pass one).

The runtime never generates weights itself (that needs the toolkit); a missing file is a FileNotFoundError
naming the command that makes it.

Ultralytics' ``yolo11n`` / ``yolov8n`` (``onnx_ultralytics.OnnxUltralyticsDetector``, RGB, ORT) have no seeded
variant: they run the given ``onnx`` or the shipped trained file (``train-detector --arch yolo11n``).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ldvrl_runtime import paths
from ldvrl_runtime.detectors.archs import ULTRALYTICS_ARCHS, YOLO_ARCHS
from ldvrl_runtime.detectors.base import Detector, InputKind
from ldvrl_runtime.detectors.darknet_yolo import DarknetYoloDetector
from ldvrl_runtime.detectors.model_files import (
    DIR_MANIFEST_NAME,
    SIDECAR_SUFFIX,
    read_sidecar,
    regenerate_command,
    sha256_file,
)
from ldvrl_runtime.detectors.segmask import SegMaskDetector
from ldvrl_runtime.frames import DEFAULT_MAX_DEPTH_M, INPUT_KINDS, FrameSpec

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
        seed: None (default): the shipped trained model when there is one (1 class), else the seeded weights
            of seed 0; a number: the generated (untrained) weights of that seed, trained ones or not (timing).
            Only when ``weights`` / ``onnx`` is None (YOLO).
        conf_threshold: minimum objectness x class probability (YOLO).
        target_id: the target's id in a segmentation mask (seg).
        onnx: an ONNX model instead of the generated export (YOLO, ``backend="ort"``).
        cfg: a darknet cfg instead of the shipped one (YOLO).
        weights: darknet weights for ``cfg`` instead of the generated ones (YOLO, ``backend="opencv"``).
        graph_optimization_level: ORT graph optimisation level.
        allow_spinning: ORT worker threads spin while idle.
        winograd: OpenCV DNN Winograd convolutions.
        max_depth_m: the depth range a depth network's input is normalised over (the camera's clip range).
    """

    input_kind: str = "depth"
    backend: str | None = None
    size: tuple[int, int] = (128, 96)
    threads: int = 1
    classes: int = 1
    seed: int | None = None
    conf_threshold: float = 0.25
    target_id: int | None = None
    onnx: str | None = None
    cfg: str | None = None
    weights: str | None = None
    graph_optimization_level: str = "all"
    allow_spinning: bool = False
    winograd: bool = True
    max_depth_m: float = DEFAULT_MAX_DEPTH_M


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


def detector_maker(name: str, spec: FrameSpec, threads: int, input_kind: str | None = None,
                   seed: int | None = None) -> tuple[Callable[[Any], Detector], Detector | None]:
    """(``EpisodeStart -> Detector``, the detector when it does not depend on the episode) for a policy's frames.

    What ``ldvrl-run`` and ``ldvrl-bench dataset bag`` hand to ``pipeline.serve`` (``detector_for``). A YOLO
    reads ``input_kind`` frames (default: ``spec.input_kind``, the policy's); the Tracker feeds it that channel
    of each frame, so an RGB YOLO under a depth policy sees RGB. ``seed``: the seeded untrained weights even
    when a trained model is shipped (else the registry prefers the trained one). The ``seg`` detector is built
    per episode, from the episode's target id.

    Raises:
        ValueError: unknown name or input kind, or (per episode) a source that gives no target id to ``seg``.
        FileNotFoundError: a YOLO's model file is missing.
    """
    entry = get_detector(name)
    base = DetectorOptions(input_kind=input_kind or spec.input_kind, threads=threads, seed=seed,
                           max_depth_m=spec.max_depth_m)
    if entry.frame_kind(base) != "segmentation":
        fixed = build_detector(name, base)
        return (lambda ev: fixed), fixed

    def for_episode(ev: Any) -> Detector:
        if ev.target_id is None:
            raise ValueError(f"detector {name!r} needs the target's segmentation id, which this source does not give")
        return build_detector(name, DetectorOptions(target_id=int(ev.target_id), threads=threads))

    return for_episode, None


# ---------------------------------------------------------------------- the built-in detectors
def _build_seg(options: DetectorOptions) -> Detector:
    if options.target_id is None:
        raise ValueError("the seg detector needs the target's id in the segmentation mask (target_id)")
    return SegMaskDetector(target_id=int(options.target_id))


#: Where a YOLO detector's files come from (module docstring).
MODEL_SOURCES = ("given", "trained", "seeded")
_MODEL_SUFFIXES = {".onnx": "ort", ".weights": "opencv"}


@dataclass(frozen=True)
class TrainedModel:
    """One shipped trained YOLO file (an ``.onnx`` for ORT, or a darknet ``.weights`` with its cfg for OpenCV).

    Attributes:
        arch: ``YOLO_ARCHS`` member (the record's ``arch``, else the file name's prefix).
        input_kind: ``"rgb"`` or ``"depth"`` (the record's ``input_kind`` / ``input``, else a name token).
        backend: ``"ort"`` (.onnx) or ``"opencv"`` (.weights).
        path: the model file.
        cfg: the darknet cfg of a ``.weights`` (None for ONNX: the cfg is in its metadata).
        record: the sidecar and ``manifest.json`` entry merged (sha256, dataset, test mAP...).
    """

    arch: str
    input_kind: str
    backend: str
    path: Path
    cfg: Path | None = None
    record: dict[str, Any] = field(default_factory=dict, compare=False)


def _arch_of(name: str, record: dict[str, Any]) -> str | None:
    arch = record.get("arch")
    if isinstance(arch, str):
        return arch if arch in YOLO_ARCHS + ULTRALYTICS_ARCHS else None
    matches = [a for a in YOLO_ARCHS + ULTRALYTICS_ARCHS if name.startswith(a + "-")]
    return max(matches, key=len) if matches else None  # yolov4-tiny-... is not a yolov4-...


def _input_kind_of(stem: str, record: dict[str, Any]) -> str | None:
    kind = record.get("input_kind", record.get("input"))
    if isinstance(kind, str):
        return kind if kind in INPUT_KINDS else None
    tokens = set(re.split(r"[-._]", stem)) & set(INPUT_KINDS)
    return tokens.pop() if len(tokens) == 1 else None


def _cfg_of(path: Path, record: dict[str, Any]) -> Path | None:
    """The cfg of a trained ``.weights``: its record's ``cfg`` (or that name in its folder), else ``<stem>.cfg``."""
    named = record.get("cfg")
    candidates = [Path(named), path.parent / Path(named).name] if isinstance(named, str) else []
    candidates.append(path.with_suffix(".cfg"))
    return next((c for c in candidates if c.is_file()), None)


def trained_models(folder: str | Path | None = None) -> list[TrainedModel]:
    """The trained YOLO files shipped in ``folder`` (default ``paths.weights_dir()``), sorted by file name.

    A file counts when its sidecar (``<file>.manifest.json``) or its entry in the folder's ``manifest.json``
    says ``"trained": true``; files whose architecture or input kind cannot be told are left out. The files'
    sha256 are checked when a detector loads them, not here.

    Raises:
        ValueError: the folder's ``manifest.json`` or a sidecar is not valid JSON.
    """
    d = Path(folder) if folder is not None else paths.weights_dir()
    if not d.is_dir():
        return []
    entries: dict[str, Any] = {}
    dm = d / DIR_MANIFEST_NAME
    if dm.is_file():
        try:
            entries = json.loads(dm.read_text(encoding="utf-8")).get("files", {})
        except (json.JSONDecodeError, UnicodeDecodeError, AttributeError) as exc:
            raise ValueError(f"{dm}: manifest is not a valid JSON object with 'files' ({exc})") from None
    found = []
    for p in sorted(d.iterdir()):
        backend = _MODEL_SUFFIXES.get(p.suffix)
        if backend is None or p.name.endswith(SIDECAR_SUFFIX) or not p.is_file():
            continue
        entry = entries.get(p.name)
        record = {**(entry if isinstance(entry, dict) else {}), **(read_sidecar(p) or {})}
        if record.get("trained") is not True:
            continue
        arch, kind = _arch_of(p.name, record), _input_kind_of(p.stem, record)
        if arch is None or kind is None:
            continue
        cfg = _cfg_of(p, record) if backend == "opencv" else None
        if backend == "opencv" and cfg is None:
            continue  # a .weights without its cfg cannot be loaded
        found.append(TrainedModel(arch, kind, backend, p, cfg, record))
    return found


def find_trained(arch: str, input_kind: str, backend: str, folder: str | Path | None = None) -> TrainedModel | None:
    """The shipped trained model for (arch, input kind, backend): the first by file name, or None."""
    return next((m for m in trained_models(folder)
                 if (m.arch, m.input_kind, m.backend) == (arch, input_kind, backend)), None)


@dataclass(frozen=True)
class YoloFiles:
    """The files a YOLO build uses and where they come from.

    Attributes:
        source: ``"given"``, ``"trained"`` or ``"seeded"`` (``MODEL_SOURCES``).
        backend: ``"ort"`` or ``"opencv"``.
        cfg: the darknet cfg (OpenCV; for ORT the cfg the ONNX export was made from, when known).
        weights: the darknet weights (OpenCV).
        onnx: the ONNX model (ORT).
        seed: the weights seed of seeded files (None otherwise).
        from_onnx: a trained model's shipped ONNX whose regenerated darknet weights (in the cache) ``weights``
            is, for OpenCV (``ldvrl-bench darknet-detector --onnx ...`` makes them).
    """

    source: str
    backend: str
    cfg: Path | None
    weights: Path | None
    onnx: Path | None
    seed: int | None = None
    from_onnx: Path | None = None

    @property
    def model_path(self) -> Path | None:
        """The file the backend loads (the ONNX for ORT, the weights for OpenCV)."""
        return self.onnx if self.backend == "ort" else self.weights

    def label(self) -> str:
        """One line for summaries: ``trained weights/x.onnx``, ``seeded untrained (seed 0)``, ``given x.onnx``."""
        if self.source == "seeded":
            return f"seeded untrained (seed {self.seed}: boxes meaningless, for timing)"
        p = self.model_path
        if self.from_onnx is not None:  # OpenCV on the darknet weights regenerated into the cache
            return f"trained {p} (regenerated from {self.from_onnx.parent.name}/{self.from_onnx.name})"
        shown = p if p is None or self.source == "given" else Path(p.parent.name) / p.name
        return f"{self.source} {shown}"


def yolo_files(arch: str, options: DetectorOptions) -> YoloFiles:
    """Which files ``build_detector(arch, options)`` loads (module docstring's order); no file is opened.

    Raises:
        ValueError: a class count without a shipped cfg, or a bad input kind.
    """
    backend = options.backend or YOLO_BACKENDS[0]
    if options.cfg is None and options.classes not in SHIPPED_CLASSES:
        raise ValueError(f"classes must be one of {SHIPPED_CLASSES} (the shipped cfgs), got {options.classes!r}")
    given = options.onnx if backend == "ort" else options.weights
    cfg = Path(options.cfg) if options.cfg is not None else (
        paths.weights_dir() / shipped_cfg_name(arch, options.classes, options.input_kind))
    if given is not None:
        return YoloFiles("given", backend, cfg, None if backend == "ort" else Path(given),
                         Path(given) if backend == "ort" else None)
    if options.seed is None and options.cfg is None and options.classes == 1:
        trained = find_trained(arch, options.input_kind, backend)
        if trained is not None:
            return YoloFiles("trained", backend, trained.cfg, trained.path if backend == "opencv" else None,
                             trained.path if backend == "ort" else None)
        shipped = find_trained(arch, options.input_kind, "ort") if backend == "opencv" else None
        if shipped is not None:  # OpenCV reads the darknet weights regenerated from the shipped ONNX
            named = shipped.record.get("cfg")
            cfg = shipped.path.parent / Path(named).name if isinstance(named, str) else shipped.path.with_suffix(".cfg")
            return YoloFiles("trained", backend, cfg, paths.yolo_cache_dir() / f"{shipped.path.stem}.weights", None,
                             from_onnx=shipped.path)
    seed = 0 if options.seed is None else int(options.seed)
    weights, onnx = generated_model_paths(cfg, seed)
    return YoloFiles("seeded", backend, cfg, weights, onnx, seed)


def model_summary(name: str, options: DetectorOptions | None = None) -> str:
    """One line naming the detector and, for a YOLO, which files it runs (what the CLIs print and record)."""
    entry = get_detector(name)
    opts = options or DetectorOptions()
    kind = entry.frame_kind(opts)
    if name in ULTRALYTICS_ARCHS:
        given = options is not None and options.onnx is not None
        found = None if given else find_trained(name, kind, "ort")
        label = (f"given {opts.onnx}" if given else "no trained file shipped" if found is None
                 else f"trained {found.path.parent.name}/{found.path.name}")
        return f"{name} ({kind}, ort): {label}"
    if name not in YOLO_ARCHS:
        return f"{name} ({kind})"
    return f"{name} ({kind}, {entry.backend(opts)}): {yolo_files(name, opts).label()}"


def _check_regenerated(weights: Path, onnx: Path) -> None:
    """The darknet weights regenerated from a shipped trained ONNX exist and were made from that very file.

    Raises:
        FileNotFoundError: not regenerated yet (the message names the command).
        ValueError: made from another version of the ONNX file (the same command refreshes it).
    """
    make = f"ldvrl-bench darknet-detector --onnx {onnx}"
    if not weights.is_file():
        raise FileNotFoundError(f"the trained model {onnx.name} runs on OpenCV from darknet weights regenerated "
                                f"into {weights}, which do not exist; create them with `{make}`")
    made_from = (read_sidecar(weights) or {}).get("from_onnx_sha256")
    if made_from != sha256_file(onnx):
        raise ValueError(f"{weights} was not regenerated from the current {onnx.name}; refresh it with `{make}`")


def _yolo_builder(arch: str) -> Callable[[DetectorOptions], Detector]:
    def build(options: DetectorOptions) -> Detector:
        files = yolo_files(arch, options)
        seed = 0 if files.seed is None else files.seed
        ensure = (f"ldvrl-bench weights ensure --arch {arch} --classes {options.classes} --input "
                  f"{options.input_kind} --seed {seed}")
        if files.backend == "opencv":
            assert files.weights is not None and files.cfg is not None
            if files.from_onnx is not None:
                _check_regenerated(files.weights, files.from_onnx)
            if files.source == "seeded" and not files.weights.is_file():
                make = ensure if options.cfg is None else regenerate_command("weights", cfg=files.cfg,
                                                                             path=files.weights)
                raise FileNotFoundError(f"generated {arch} weights not found: {files.weights}; create them with "
                                        f"`{make}`")
            det: Detector = DarknetYoloDetector(files.cfg, files.weights, size=options.size, threads=options.threads,
                                                winograd=options.winograd, conf_threshold=options.conf_threshold,
                                                max_depth_m=options.max_depth_m)
        else:
            from ldvrl_runtime.detectors.onnx_yolo import OnnxYoloDetector  # lazy: imports onnxruntime

            assert files.onnx is not None
            if files.source == "seeded" and not files.onnx.is_file():
                make = ensure if options.cfg is None else regenerate_command("onnx", path=files.onnx)
                raise FileNotFoundError(f"generated {arch} ONNX model not found: {files.onnx}; create it with "
                                        f"`{make}`")
            det = OnnxYoloDetector(files.onnx, size=options.size, intra_op_threads=options.threads,
                                   graph_optimization_level=options.graph_optimization_level,
                                   allow_spinning=options.allow_spinning, conf_threshold=options.conf_threshold,
                                   max_depth_m=options.max_depth_m)
        if det.input_kind.value != options.input_kind:
            raise ValueError(f"{files.model_path} reads {det.input_kind.value} frames, not {options.input_kind!r}")
        return det

    return build


def _ultralytics_builder(arch: str) -> Callable[[DetectorOptions], Detector]:
    def build(options: DetectorOptions) -> Detector:
        from ldvrl_runtime.detectors.onnx_ultralytics import OnnxUltralyticsDetector  # lazy: imports onnxruntime

        path: Path | None = Path(options.onnx) if options.onnx is not None else None
        if path is None:
            found = find_trained(arch, InputKind.RGB.value, "ort")
            if found is None:
                raise FileNotFoundError(f"no trained {arch} in {paths.weights_dir()}; train and ship one with "
                                        f"`ldvrl-bench train-detector --arch {arch} --data DIR --out runs/NAME` and "
                                        f"`ldvrl-bench ship-detector --run runs/NAME --name {arch}-target-rgb`, "
                                        f"or pass its ONNX file")
            path = found.path
        det = OnnxUltralyticsDetector(path, size=options.size, intra_op_threads=options.threads,
                                      graph_optimization_level=options.graph_optimization_level,
                                      allow_spinning=options.allow_spinning, conf_threshold=options.conf_threshold,
                                      max_depth_m=options.max_depth_m)
        if det.input_kind is not InputKind.RGB:
            raise ValueError(f"{path} reads {det.input_kind.value} frames; the {arch} detector reads rgb")
        return det

    return build


register(DetectorEntry("seg", (InputKind.SEGMENTATION.value,), ("numpy",), _build_seg,
                       "box of the target's pixels in the segmentation mask (the paper's proposed detector)"))
register(DetectorEntry("yolov4-tiny", INPUT_KINDS, YOLO_BACKENDS, _yolo_builder("yolov4-tiny"),
                       "YOLOv4-tiny on depth or RGB frames (the shipped trained model when there is one, "
                       "else seeded untrained weights)"))
register(DetectorEntry("yolov4", INPUT_KINDS, YOLO_BACKENDS, _yolo_builder("yolov4"),
                       "YOLOv4 on depth or RGB frames (the shipped trained model when there is one, "
                       "else seeded untrained weights)"))
for _arch, _title in (("yolo11n", "YOLO11n"), ("yolov8n", "YOLOv8n")):
    register(DetectorEntry(_arch, (InputKind.RGB.value,), ("ort",), _ultralytics_builder(_arch),
                           f"Ultralytics {_title} on RGB frames (ONNX Runtime; the shipped trained model, from "
                           f"`train-detector --arch {_arch}`)"))
