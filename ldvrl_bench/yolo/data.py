"""Reader of the detection dataset (``ldvrl-bench dataset detect``'s layout) for training.

The layout (``DIR/manifest.json``, ``DIR/<kind>/images/<split>/NNNNNN.png``, ``DIR/<kind>/labels/<split>/
NNNNNN.txt`` with YOLO lines ``cls cx cy w h`` normalised to the image, an empty file = no target) is
written by ``ldvrl_bench.data.detect``; this module only reads it, checks it, and turns a frame into the
network input exactly as the runtime's YOLO detectors do (``ldvrl_runtime.detectors.yolo``: the same
``letterbox`` geometry, ``DEFAULT_PAD_VALUE`` and normalisation: RGB / 255, depth code / 255), so the trained
network sees in training what it sees deployed.

Every split is read whole into memory (6000 frames of 128x72 RGB are 170 MB as uint8), once.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ldvrl_bench.data.detect import DATASET_FORMAT, SPLITS  # the writer defines the layout, once
from ldvrl_runtime.detectors.base import InputKind
from ldvrl_runtime.detectors.yolo import DEFAULT_PAD_VALUE, Letterbox, letterbox
from ldvrl_runtime.frames import INPUT_KINDS

#: Normalised label coordinates may exceed [0, 1] by this much (float formatting), no more.
LABEL_TOLERANCE = 1e-4


@dataclass
class DetectSplit:
    """One split of one input kind, in memory.

    Attributes:
        kind: ``"rgb"`` or ``"depth"``.
        split: ``"train"``, ``"val"`` or ``"test"``.
        stems: file stems (``"000123"``), sorted.
        images: (N, H, W, C) uint8: RGB, or the depth codes with C = 1.
        boxes: per image a (k, 5) float32 array ``cls, x1, y1, x2, y2`` in frame pixels (pixel edges).
    """

    kind: str
    split: str
    stems: list[str]
    images: np.ndarray
    boxes: list[np.ndarray]

    def __len__(self) -> int:
        return len(self.stems)

    @property
    def frame_size(self) -> tuple[int, int]:
        """(width, height) of the frames."""
        return int(self.images.shape[2]), int(self.images.shape[1])


def read_manifest(data_dir: str | os.PathLike[str]) -> dict:
    """The dataset's ``manifest.json``, checked for the format and the class list.

    Raises:
        ValueError: not a dataset folder, or a manifest of another format.
    """
    d = Path(data_dir)
    if not d.is_dir():
        raise ValueError(f"--data {d} is not a folder (make one with `ldvrl-bench dataset detect --out {d}`)")
    path = d / "manifest.json"
    if not path.is_file():
        raise ValueError(f"--data {d} is not a detection dataset: it has no manifest.json "
                         f"(make one with `ldvrl-bench dataset detect --out DIR`)")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path} is not valid JSON ({e}); regenerate the dataset") from e
    if not isinstance(manifest, dict) or manifest.get("format") != DATASET_FORMAT:
        got = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise ValueError(f"{path}: format {got!r}, expected {DATASET_FORMAT!r}")
    classes = manifest.get("classes")
    if not isinstance(classes, list) or not classes:
        raise ValueError(f"{path}: 'classes' must be a non-empty list of names, got {classes!r}")
    return manifest


def parse_label_file(path: Path, width: int, height: int, n_classes: int) -> np.ndarray:
    """One YOLO label file -> (k, 5) float32 ``cls, x1, y1, x2, y2`` in pixels.

    Args:
        path: the ``.txt`` file (empty = no target).
        width: image width in pixels.
        height: image height in pixels.
        n_classes: the network's class count; a larger class id is an error.

    Raises:
        ValueError: a malformed line, a class id outside ``[0, n_classes)``, or a box outside the image.
    """
    rows = []
    for no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        where = f"{path}:{no}"
        try:
            if len(parts) != 5:
                raise ValueError
            cls_f = float(parts[0])
            cx, cy, w, h = (float(v) for v in parts[1:])
        except ValueError:
            raise ValueError(f"{where}: expected 'class cx cy w h', got {line.strip()!r}") from None
        if cls_f != int(cls_f) or not 0 <= int(cls_f) < n_classes:
            raise ValueError(f"{where}: class id {parts[0]} is outside the cfg's {n_classes} class(es) "
                             f"(valid: 0..{n_classes - 1})")
        x1, y1, x2, y2 = cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2
        tol = LABEL_TOLERANCE
        if not (w > 0 and h > 0 and x1 >= -tol and y1 >= -tol and x2 <= 1 + tol and y2 <= 1 + tol):
            raise ValueError(f"{where}: box cx={cx} cy={cy} w={w} h={h} is not inside the image "
                             f"(normalised edges must lie in [0, 1], sizes > 0)")
        rows.append([int(cls_f), max(x1, 0.0) * width, max(y1, 0.0) * height, min(x2, 1.0) * width,
                     min(y2, 1.0) * height])
    return np.asarray(rows, dtype=np.float32).reshape(-1, 5)


def load_split(data_dir: str | os.PathLike[str], kind: str, split: str, n_classes: int = 1,
               limit: int | None = None) -> DetectSplit:
    """Read every image and label of one split of one input kind.

    Args:
        data_dir: the dataset folder.
        kind: ``"rgb"`` or ``"depth"``.
        split: ``"train"``, ``"val"`` or ``"test"``.
        n_classes: the network's class count (labels are checked against it).
        limit: read only the first ``limit`` frames (sorted by stem); None = all.

    Raises:
        ValueError: missing folders, no images, an image without its label, unreadable or odd-sized
            images, or a bad label.
    """
    if kind not in INPUT_KINDS:
        raise ValueError(f"input kind must be one of {list(INPUT_KINDS)}, got {kind!r}")
    if split not in SPLITS:
        raise ValueError(f"split must be one of {list(SPLITS)}, got {split!r}")
    manifest = read_manifest(data_dir)
    if len(manifest["classes"]) > n_classes:
        raise ValueError(f"{data_dir}: the dataset has {len(manifest['classes'])} classes "
                         f"({manifest['classes']}) but the cfg has {n_classes}")
    img_dir = Path(data_dir) / kind / "images" / split
    lab_dir = Path(data_dir) / kind / "labels" / split
    if not img_dir.is_dir():
        raise ValueError(f"{data_dir}: no {kind}/images/{split}/ folder (the dataset was written "
                         f"without --input {kind}?)")
    files = sorted(img_dir.glob("*.png"))[:limit]
    if not files:
        raise ValueError(f"{img_dir} holds no .png images")
    images, boxes, stems = [], [], []
    shape = None
    for f in files:
        lab = lab_dir / f"{f.stem}.txt"
        if not lab.is_file():
            raise ValueError(f"{f} has no label file {lab}")
        flag = cv2.IMREAD_COLOR if kind == "rgb" else cv2.IMREAD_UNCHANGED
        img = cv2.imread(str(f), flag)
        if img is None:
            raise ValueError(f"{f} is not a readable PNG")
        if kind == "rgb":
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        else:
            if img.ndim != 2 or img.dtype != np.uint8:
                raise ValueError(f"{f}: a depth image must be 8-bit grey (uint8 depth codes), got "
                                 f"{img.dtype} shape {img.shape}")
            img = img[:, :, None]
        if shape is None:
            shape = img.shape
        elif img.shape != shape:
            raise ValueError(f"{f} is {img.shape[1]}x{img.shape[0]}, the split's first image is "
                             f"{shape[1]}x{shape[0]}")
        h, w = img.shape[:2]
        boxes.append(parse_label_file(lab, w, h, n_classes))
        images.append(img)
        stems.append(f.stem)
    return DetectSplit(kind, split, stems, np.stack(images), boxes)


def pad_value(kind: str) -> float:
    """The letterbox padding of ``kind`` in normalised units (the runtime's ``DEFAULT_PAD_VALUE``)."""
    return DEFAULT_PAD_VALUE[InputKind(kind)]


def to_network_input(frame: np.ndarray, kind: str, net_w: int, net_h: int) -> tuple[np.ndarray, Letterbox]:
    """One frame -> the (C, net_h, net_w) float32 network input, as ``YoloDetector.preprocess`` builds it.

    Args:
        frame: (H, W, C) uint8 (RGB, or depth codes with C = 1), or float32 already normalised to [0, 1].
        kind: ``"rgb"`` or ``"depth"``.
        net_w: network width.
        net_h: network height.

    Returns:
        (input, the letterbox geometry: ``x_net = x * new_w / frame_w + pad_x``).
    """
    h, w = frame.shape[:2]
    g = letterbox(w, h, net_w, net_h)
    x = frame
    if (g.new_w, g.new_h) != (w, h):  # resize before normalising, as the runtime does
        x = cv2.resize(x, (g.new_w, g.new_h), interpolation=cv2.INTER_LINEAR).reshape(g.new_h, g.new_w, -1)
    if x.dtype == np.uint8:
        x = x.astype(np.float32) * np.float32(1.0 / 255.0)
    out = np.full((x.shape[2], net_h, net_w), pad_value(kind), dtype=np.float32)
    out[:, g.pad_y:g.pad_y + g.new_h, g.pad_x:g.pad_x + g.new_w] = np.moveaxis(x, 2, 0)
    return out, g


def boxes_to_network(boxes: np.ndarray, g: Letterbox) -> np.ndarray:
    """(k, 5) ``cls, x1, y1, x2, y2`` frame pixels -> the same in network-input pixels."""
    out = boxes.astype(np.float32).copy()
    out[:, 1::2] = out[:, 1::2] * (g.new_w / g.frame_w) + g.pad_x
    out[:, 2::2] = out[:, 2::2] * (g.new_h / g.frame_h) + g.pad_y
    return out
