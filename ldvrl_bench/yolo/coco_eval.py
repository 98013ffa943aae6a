"""COCO evaluation of any ``Detector`` over one split of a detection dataset (``ldvrl-bench eval-detector``).

The numbers are pycocotools' ``COCOeval`` (bbox), not a hand-rolled mAP: mAP@0.5 (AP at IoU 0.5),
mAP@0.5:0.95 (AP averaged over IoU 0.50, 0.55, ..., 0.95), each with COCO's 101-point interpolated
precision, and AR (maximum recall given 1, 10, 100 detections per image).

Area buckets: COCO's small / medium / large split at 32x32 and 96x96 px, which is meaningless at 128x72
(every box would be "small" or "medium"); ``AREA_RANGES`` puts the splits at 8x8 and 24x24 px instead (what
the detection dataset's boxes span: about the 5th percentile and the upper quartile of the box sizes; see
``datasets/README.md``).

The ground truth is the split's COCO file (``annotations/<split>.json``, the dataset contract); the frames are
the split's PNGs of the kind the detector reads: RGB as is, depth decoded from its uint8 codes to metres
(``frames.dequantize_depth``), so the detector normalises it exactly as it does at run time.
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ldvrl_bench.data.detect import CATEGORY_ID, SPLITS
from ldvrl_bench.yolo.data import read_manifest
from ldvrl_runtime.detectors.base import Detection, Detector
from ldvrl_runtime.frames import DEFAULT_MAX_DEPTH_M, INPUT_KINDS, dequantize_depth

#: COCOeval's area ranges, relabelled for 128x72 frames: small < 8x8 px <= medium < 24x24 px <= large.
AREA_RANGES = {"all": (0.0, 1e10), "small": (0.0, 8.0**2), "medium": (8.0**2, 24.0**2), "large": (24.0**2, 1e10)}
#: COCOeval.stats, in its order (bbox): what each of the 12 numbers is.
STAT_NAMES = ("map50_95", "map50", "map75", "map50_95_small", "map50_95_medium", "map50_95_large",
              "ar1", "ar10", "ar100", "ar100_small", "ar100_medium", "ar100_large")


@dataclass(frozen=True)
class DetectionSplit:
    """One split of a detection dataset, validated: its COCO ground truth and where its images are.

    Attributes:
        root: the dataset folder.
        split: "train", "val" or "test".
        kind: the image kind read ("rgb" or "depth").
        gt: the COCO ground-truth dict (images, annotations, categories).
        classes: the dataset's class names (manifest ``classes``).
        image_size: (width, height) of every image.
        max_depth_m: the depth codes' range (decoding depth PNGs).
        manifest_path: the manifest file.
    """

    root: Path
    split: str
    kind: str
    gt: dict[str, Any]
    classes: tuple[str, ...]
    image_size: tuple[int, int]
    max_depth_m: float
    manifest_path: Path

    @property
    def image_dir(self) -> Path:
        return self.root / self.kind / "images" / self.split

    def read_frame(self, image: dict[str, Any]) -> np.ndarray:
        """The frame a detector reads for one COCO image entry: RGB (H, W, 3) uint8 or depth (H, W) metres.

        Raises:
            ValueError: the PNG is missing, unreadable or not the size the manifest says.
        """
        path = self.image_dir / str(image["file_name"])
        flag = cv2.IMREAD_COLOR if self.kind == "rgb" else cv2.IMREAD_UNCHANGED
        img = cv2.imread(str(path), flag) if path.is_file() else None
        if img is None:
            raise ValueError(f"image {path} is missing or not a readable PNG (dataset {self.root})")
        w, h = self.image_size
        want = (h, w, 3) if self.kind == "rgb" else (h, w)
        if img.shape != want or img.dtype != np.uint8:
            raise ValueError(f"image {path} is {img.dtype} {img.shape}, expected uint8 {want}")
        if self.kind == "rgb":
            return np.ascontiguousarray(img[..., ::-1])
        return dequantize_depth(img, self.max_depth_m)


def _fail(root: Path, what: str) -> ValueError:
    return ValueError(f"{root} is not a usable detection dataset: {what}")


def load_split(data_dir: str | Path, split: str = "test", kind: str = "rgb") -> DetectionSplit:
    """Read and check one split of a detection dataset (the contract's layout, ``datasets/README.md``).

    Args:
        data_dir: the dataset folder (with ``manifest.json``).
        split: "train", "val" or "test".
        kind: "rgb" or "depth": which images to read.

    Returns:
        The validated split.

    Raises:
        ValueError: unknown split or kind; a missing, empty or malformed dataset folder or COCO file; an image
            or box that contradicts the manifest (a box outside the image, an unknown category, ...).
    """
    root = Path(data_dir).expanduser()
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose from {', '.join(SPLITS)}")
    if kind not in INPUT_KINDS:
        raise ValueError(f"unknown input kind {kind!r}; choose from {', '.join(INPUT_KINDS)}")
    manifest = read_manifest(root)  # THE manifest check of the dataset readers (folder, JSON, format, classes)
    manifest_path = root / "manifest.json"
    try:
        classes = tuple(str(c) for c in manifest["classes"])
        width, height = (int(v) for v in manifest["image_size"])
        inputs = list(manifest["inputs"])
        # not in every writer's manifest (the contract's depth code is over frames.DEFAULT_MAX_DEPTH_M)
        max_depth = float(manifest.get("max_depth_m", DEFAULT_MAX_DEPTH_M))
    except (KeyError, TypeError, ValueError) as e:
        raise _fail(root, f"manifest.json lacks or garbles {e}") from None
    if kind not in inputs:
        raise ValueError(f"{root} has no {kind} images (it has {', '.join(inputs)}); regenerate it with "
                         f"`ldvrl-bench dataset detect --input {kind}` or evaluate a {' or '.join(inputs)} model")
    ann_path = root / "annotations" / f"{split}.json"
    try:
        gt = json.loads(ann_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise _fail(root, f"annotations/{split}.json is missing") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise _fail(root, f"annotations/{split}.json is not JSON ({e})") from None
    check_coco(gt, f"{ann_path}", classes, (width, height))
    return DetectionSplit(root, split, kind, gt, classes, (width, height), max_depth, manifest_path)


def check_coco(gt: Any, source: str, classes: tuple[str, ...], image_size: tuple[int, int]) -> None:
    """Check a COCO ground-truth dict against the dataset's classes and image size.

    Raises:
        ValueError: a missing list, an image of another size, an annotation of an unknown image or category,
            or a box that is empty or reaches outside its image (the message names the annotation).
    """
    if not isinstance(gt, dict) or not all(isinstance(gt.get(k), list) for k in ("images", "annotations",
                                                                                  "categories")):
        raise ValueError(f"{source}: a COCO file needs lists 'images', 'annotations' and 'categories'")
    if not gt["images"]:
        raise ValueError(f"{source}: the split has no images")
    cat_ids = {c.get("id") for c in gt["categories"] if isinstance(c, dict)}
    if cat_ids != set(range(1, len(classes) + 1)):
        raise ValueError(f"{source}: categories {sorted(cat_ids, key=str)} disagree with the manifest's "
                         f"{len(classes)} class(es) {list(classes)} (expected ids 1..{len(classes)})")
    w, h = image_size
    ids = set()
    for im in gt["images"]:
        if not isinstance(im, dict) or not {"id", "file_name", "width", "height"} <= set(im):
            raise ValueError(f"{source}: an image entry lacks id / file_name / width / height: {im!r}")
        if (im["width"], im["height"]) != (w, h):
            raise ValueError(f"{source}: image {im['id']} is {im['width']}x{im['height']}, the manifest says {w}x{h}")
        ids.add(im["id"])
    for a in gt["annotations"]:
        try:
            x, y, bw, bh = (float(v) for v in a["bbox"])
            image_id, cat = a["image_id"], a["category_id"]
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{source}: malformed annotation {a!r} (needs bbox [x, y, w, h], image_id, "
                             "category_id)") from None
        if image_id not in ids:
            raise ValueError(f"{source}: annotation {a.get('id')} refers to image {image_id}, not in the split")
        if cat not in cat_ids:
            raise ValueError(f"{source}: annotation {a.get('id')} has category {cat}, but the dataset has "
                             f"{len(classes)} class(es) (ids 1..{len(classes)})")
        if not (bw > 0 and bh > 0 and x >= 0 and y >= 0 and x + bw <= w and y + bh <= h):
            raise ValueError(f"{source}: annotation {a.get('id')} box [x={x:g}, y={y:g}, w={bw:g}, h={bh:g}] lies "
                             f"outside its {w}x{h} image (or is empty)")


def check_model_classes(detector: Detector, classes: tuple[str, ...]) -> None:
    """A YOLO's class count must be the dataset's (``layout.classes``); detectors without a layout pass.

    Raises:
        ValueError: they differ (the message names both).
    """
    layout = getattr(detector, "layout", None)
    n = getattr(layout, "classes", None)
    if n is not None and int(n) != len(classes):
        raise ValueError(f"the model has {n} classes (its cfg) but the dataset has {len(classes)} "
                         f"({', '.join(classes)}): evaluate a {len(classes)}-class model")


def detections_of(detector: Detector, frame: np.ndarray) -> list[Detection]:
    """Every detection with its score (``detect_all`` where the detector has it, else ``detect``)."""
    detect_all = getattr(detector, "detect_all", None)
    if callable(detect_all):
        return list(detect_all(frame))
    det = detector.detect(frame)
    return [] if det is None else [det]


def coco_metrics(gt: dict[str, Any], detections: list[dict[str, Any]],
                 image_ids: list[int] | None = None) -> dict[str, Any]:
    """pycocotools COCOeval (bbox) of ``detections`` against ``gt``, silenced.

    Args:
        gt: COCO ground truth (images, annotations, categories).
        detections: COCO results: {"image_id", "category_id", "bbox": [x, y, w, h], "score"} each.
        image_ids: score these images only (COCOeval ``params.imgIds``); None = every image of ``gt``.

    Returns:
        {name: value} for ``STAT_NAMES`` (None where COCO has no value: -1, e.g. no box in an area bucket),
        plus "n_images", "n_targets", "n_detections", "area_ranges".
    """
    try:
        from pycocotools.coco import COCO
        from pycocotools.cocoeval import COCOeval
    except ImportError:  # pragma: no cover - the train extra carries it
        raise RuntimeError("COCO evaluation needs pycocotools: pip install 'ldvrl-bench[train]'") from None
    quiet = io.StringIO()
    with contextlib.redirect_stdout(quiet):
        coco_gt = COCO()
        coco_gt.dataset = {"images": list(gt["images"]), "annotations": [dict(a) for a in gt["annotations"]],
                           "categories": list(gt["categories"])}
        for a in coco_gt.dataset["annotations"]:
            a.setdefault("iscrowd", 0)
            a.setdefault("area", float(a["bbox"][2]) * float(a["bbox"][3]))
        coco_gt.createIndex()
        if detections:
            coco_dt = coco_gt.loadRes([dict(d) for d in detections])
        else:  # loadRes refuses an empty list: an empty result set is a COCO with no annotations
            coco_dt = COCO()
            coco_dt.dataset = {"images": list(gt["images"]), "annotations": [], "categories": list(gt["categories"])}
            coco_dt.createIndex()
        ev = COCOeval(coco_gt, coco_dt, iouType="bbox")
        ev.params.areaRng = [list(r) for r in AREA_RANGES.values()]
        ev.params.areaRngLbl = list(AREA_RANGES)
        if image_ids is not None:
            ev.params.imgIds = sorted(image_ids)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    out: dict[str, Any] = {name: (None if v < 0 else float(v)) for name, v in zip(STAT_NAMES, ev.stats, strict=True)}
    ids = {im["id"] for im in gt["images"]} if image_ids is None else set(image_ids)
    out.update(n_images=len(ids), n_targets=sum(a["image_id"] in ids for a in gt["annotations"]),
               n_detections=sum(d["image_id"] in ids for d in detections),
               area_ranges={k: list(v) for k, v in AREA_RANGES.items()})
    return out


def evaluate_detector(detector: Detector, split: DetectionSplit,
                      progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run ``detector`` on every image of ``split`` and score it with COCOeval.

    Args:
        detector: any detector reading ``split.kind`` frames (give YOLOs a low ``conf_threshold``, e.g. 0.001:
            AP integrates over every score).
        split: the validated split (``load_split``).
        progress: called with 1 after each image.

    Returns:
        ``coco_metrics`` plus "split", "input" and "by_source" (mAP@0.5, mAP@0.5:0.95, AR@100 over the images of
        each frame source, where the COCO images say their ``source``).

    Raises:
        ValueError: the detector reads another frame kind, or its class count is not the dataset's.
    """
    reads = getattr(detector.input_kind, "value", detector.input_kind)
    if reads != split.kind:
        raise ValueError(f"the detector reads {reads} frames but the split's images are {split.kind}: "
                         f"pass --input {reads}")
    check_model_classes(detector, split.classes)
    results: list[dict[str, Any]] = []
    for image in split.gt["images"]:
        for det in detections_of(detector, split.read_frame(image)):
            results.append({"image_id": image["id"], "category_id": CATEGORY_ID,
                            "bbox": [det.x1, det.y1, det.x2 - det.x1, det.y2 - det.y1], "score": det.confidence})
        if progress is not None:
            progress(1)
    metrics = coco_metrics(split.gt, results)
    metrics.update(split=split.split, input=split.kind)
    # the same score over each frame source (random poses vs flights: what the tracker sees), when recorded
    sources: dict[str, list[int]] = {}
    for image in split.gt["images"]:
        if "source" in image:
            sources.setdefault(str(image["source"]), []).append(image["id"])
    metrics["by_source"] = {src: {k: v for k, v in coco_metrics(split.gt, results, ids).items()
                                  if k in ("map50", "map50_95", "ar100", "n_images", "n_targets")}
                            for src, ids in sorted(sources.items())}
    return metrics
