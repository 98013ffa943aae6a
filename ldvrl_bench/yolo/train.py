"""Training YOLOv4-tiny on the detection dataset (``ldvrl-bench train-detector``).

A run folder holds everything (never overwritten without ``resume``)::

    RUN/config.json      the DetectorTrainConfig
    RUN/model.cfg        the trained cfg: the shipped architecture with k-means anchors (the single source
                         of truth for the network; every export carries it)
    RUN/checkpoint.pt    model + optimiser + position (epoch, batch) + the log rows; atomic; written every
                         ``checkpoint_every`` batches and at the end of every epoch
    RUN/log.csv          one row per epoch: loss parts, val mAP@0.5 (and @0.5:0.95), lr, seconds
    RUN/tb/              TensorBoard scalars (the same numbers)
    RUN/model.weights    darknet weights of the final model (+ sidecar manifest, ``"trained": true``)
    RUN/model.onnx       its ONNX export (``ldvrl_bench.yolo.files.export_onnx_file``)
    RUN/summary.json     result_record: config, timings, final val metrics

Resuming is exact: the epoch's shuffle comes from ``default_rng([seed, epoch])`` and each batch's
augmentation from ``default_rng([seed, epoch, batch])``, so a run killed after batch k and resumed from
its last checkpoint replays the same batches and ends with the same weights as an uninterrupted run
(tested). Everything else in a step is deterministic on CPU (no dropout; one torch thread).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ldvrl_bench.yolo import coco_eval
from ldvrl_bench.yolo.anchors import format_anchors, kmeans_anchors, mean_best_iou
from ldvrl_bench.yolo.augment import NO_AUGMENT, AugmentConfig, augment
from ldvrl_bench.yolo.cfgs import CHANNELS, DEFAULT_SIZE, yolov4_tiny_cfg
from ldvrl_bench.yolo.coco_eval import coco_metrics
from ldvrl_bench.yolo.data import DetectSplit, boxes_to_network, load_split, read_manifest, to_network_input
from ldvrl_bench.yolo.files import _write_sidecar, export_onnx_file
from ldvrl_bench.yolo.loss import LossGains, yolo_loss
from ldvrl_bench.yolo.model import DarknetYolo
from ldvrl_bench.yolo.targets import IOU_THRESH, assign
from ldvrl_runtime.configs import config_from_dict
from ldvrl_runtime.detectors.darknet_cfg import DarknetCfg
from ldvrl_runtime.detectors.model_files import sha256_file
from ldvrl_runtime.detectors.onnx_yolo import OnnxYoloDetector
from ldvrl_runtime.detectors.yolo import YoloDetector
from ldvrl_runtime.detectors.yolo_layout import YoloLayout
from ldvrl_runtime.fileio import atomic_open, write_json_atomic, write_text_atomic
from ldvrl_runtime.frames import INPUT_KINDS, dequantize_depth
from ldvrl_runtime.paths import portable_path
from ldvrl_runtime.progress import JobProgress
from ldvrl_runtime.provenance import result_record

PRECISIONS = ("bf16", "fp32")
#: Anchor masks of the trained cfgs: the stride-32 head takes the 3 largest k-means anchors, the stride-16
#: head the 3 smallest (the published "1,2,3" leaves anchor 0 unused; ours are all fit to our boxes).
TRAINED_MASKS = ("3,4,5", "0,1,2")
#: Initial objectness bias: sigmoid(-4.6) = 1 %, about one positive per 100 predictions (YOLOv4-tiny at
#: 128x96 has 3 x (8x6 + 4x3) = 180), so the first steps are not spent learning "mostly nothing".
OBJ_BIAS_INIT = -4.6
#: BN running-statistics momentum in training. Darknet's 0.01 lags ~300 steps behind the weights, which
#: makes the per-epoch validation (BN from running statistics) of a short run meaningless; 0.03 as YOLOv5.
TRAIN_BN_MOMENTUM = 0.03
CHECKPOINT = "checkpoint.pt"
LOG_FIELDS = ("epoch", "step", "loss", "box", "obj", "cls", "lr", "val_map50", "val_map50_95", "seconds")


@dataclass(frozen=True)
class DetectorTrainConfig:
    """One detector training run (``config.json`` of the run folder)."""

    data: str = ""
    """the dataset folder (``ldvrl-bench dataset detect --out DIR``)"""
    input_kind: str = "rgb"
    """which frames the network reads: "rgb" or "depth" """
    epochs: int = 15
    """passes over the train split"""
    batch: int = 32
    """images per optimiser step"""
    lr: float = 2e-3
    """AdamW peak learning rate (linear warm-up, then cosine to ``lr_final_fraction`` x lr)"""
    lr_final_fraction: float = 0.05
    """the learning rate at the last step, as a fraction of ``lr``"""
    warmup_steps: int = 200
    """steps of linear learning-rate warm-up from 0"""
    weight_decay: float = 0.01
    """AdamW decoupled weight decay of the conv kernels (not of BN parameters and biases)"""
    seed: int = 0
    """seeds the initial weights, the anchors' k-means, the shuffles and the augmentation"""
    precision: str = "bf16"
    """ "bf16": forward/backward under CPU bfloat16 autocast (loss in fp32); "fp32": plain float32"""
    width: int = DEFAULT_SIZE[0]
    """network input width (the frame is letterboxed into it as the runtime does)"""
    height: int = DEFAULT_SIZE[1]
    """network input height"""
    n_anchors_fit: int = 6
    """anchors fit by k-means (YOLOv4-tiny: 6, 3 per head)"""
    checkpoint_every: int = 50
    """also checkpoint every this many batches within an epoch (0 = at epoch ends only)"""
    train_limit: int | None = None
    """use only the first N train frames (None = all): the budget knob"""
    val_limit: int | None = None
    """evaluate on the first N val frames each epoch (None = all)"""
    gains: LossGains = field(default_factory=LossGains)
    """loss weights (box, obj, cls) and the ignore threshold"""
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    """augmentation strengths"""
    torch_threads: int = 1
    """torch intra-op threads (1 on this shared 2-core machine)"""
    channels_last: bool = True
    """train in channels-last memory format (faster oneDNN convolutions on CPU; same numbers)"""
    tensorboard: bool = True
    """write TensorBoard scalars under ``tb/``"""

    def __post_init__(self) -> None:
        if self.input_kind not in INPUT_KINDS:
            raise ValueError(f"--input must be one of {list(INPUT_KINDS)}, got {self.input_kind!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"--precision must be one of {list(PRECISIONS)}, got {self.precision!r}")
        for name in ("epochs", "batch", "n_anchors_fit"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"--lr must be > 0, got {self.lr}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DetectorTrainConfig:
        return config_from_dict(cls, d)


def trained_cfg_text(anchors: np.ndarray, channels: int, classes: int, width: int, height: int) -> str:
    """The trained cfg: YOLOv4-tiny with our anchors and masks."""
    return yolov4_tiny_cfg(width=width, height=height, channels=channels, classes=classes,
                           anchors=format_anchors(anchors), masks=TRAINED_MASKS,
                           title="YOLOv4-tiny trained by ldvrl-bench train-detector (k-means anchors)")


def fit_anchors(split: DetectSplit, cfg: DetectorTrainConfig) -> np.ndarray:
    """k-means anchors of the train split's boxes, in network pixels."""
    boxes = [boxes_to_network(b, _geometry(split, cfg)) for b in split.boxes if len(b)]
    if not boxes:
        raise ValueError(f"{cfg.data}: the train split has no labelled box; anchors cannot be fit")
    allb = np.concatenate(boxes)
    return kmeans_anchors(allb[:, 3:5] - allb[:, 1:3], cfg.n_anchors_fit, seed=cfg.seed)


def _geometry(split: DetectSplit, cfg: DetectorTrainConfig):  # type: ignore[no-untyped-def]
    return to_network_input(split.images[0], split.kind, cfg.width, cfg.height)[1]


def make_batch(split: DetectSplit, indices: np.ndarray, cfg: DetectorTrainConfig, rng: np.random.Generator | None,
               ) -> tuple[torch.Tensor, list[np.ndarray]]:
    """Images ``indices`` of ``split`` -> (the (B, C, H, W) network input, per image (k, 5) boxes in network
    pixels); augmented from ``rng`` (None: no augmentation)."""
    xs, bs = [], []
    for i in indices:
        frame, boxes = augment(split.images[i], split.boxes[i], split.kind, rng, cfg.augment) if rng is not None \
            else augment(split.images[i], split.boxes[i], split.kind, np.random.default_rng(0), NO_AUGMENT)
        x, g = to_network_input(frame, split.kind, cfg.width, cfg.height)
        xs.append(x)
        bs.append(boxes_to_network(boxes, g))
    return torch.from_numpy(np.stack(xs)), bs


class TorchYoloDetector(YoloDetector):
    """The PyTorch model behind the runtime's YOLO interface (letterbox, decode, NMS): for validation
    during training, and the PyTorch side of the OpenCV / ORT parity test."""

    name = "yolo-torch"

    def __init__(self, model: DarknetYolo, **kwargs: Any) -> None:
        super().__init__(model.cfg.layout(), **kwargs)
        self.model = model

    def _forward(self, blob: np.ndarray) -> list[np.ndarray]:
        return [o.numpy() for o in forward_eval(self.model, torch.from_numpy(blob))]

    def backend_info(self) -> dict[str, Any]:
        return {"backend": "torch", "version": torch.__version__}


def forward_eval(model: DarknetYolo, x: torch.Tensor) -> list[torch.Tensor]:
    """Inference forward in float32 (BN from running statistics), restoring the model's mode."""
    was = model.training
    model.eval()
    try:
        with torch.no_grad():
            return [o.float() for o in model(x)]
    finally:
        model.train(was)


def detections_for_split(model: DarknetYolo, split: DetectSplit, cfg: DetectorTrainConfig,
                         conf_threshold: float = 0.001) -> list[list[tuple[float, float, float, float, float]]]:
    """Every detection (x1, y1, x2, y2, score) in frame pixels of every frame, through the runtime's postprocess."""
    det = TorchYoloDetector(model, size=(cfg.width, cfg.height), conf_threshold=conf_threshold)
    first = split.images[0]
    det.preprocess(first if split.kind == "rgb" else dequantize_depth(first[:, :, 0]))  # sets the geometry
    out = []
    for start in range(0, len(split), 64):
        idx = np.arange(start, min(start + 64, len(split)))
        x, _ = make_batch(split, idx, cfg, None)
        raws = [o.numpy() for o in forward_eval(model, x)]
        for j in range(len(idx)):
            dets = det.postprocess([r[j:j + 1] for r in raws])
            out.append([(d.x1, d.y1, d.x2, d.y2, d.confidence) for d in dets])
    return out


def coco_map(split: DetectSplit, detections: list[list[tuple[float, float, float, float, float]]]) -> dict[str, float]:
    """mAP@0.5 and mAP@0.5:0.95 of ``detections`` against the split's labels, by THE COCO evaluation
    (``ldvrl_bench.yolo.coco_eval.coco_metrics``: pycocotools). The run's own validation number; the reported
    test mAP is ``ldvrl-bench eval-detector``'s on the exported file."""
    w, h = split.frame_size
    images: list[dict[str, Any]] = []
    anns: list[dict[str, Any]] = []
    dets: list[dict[str, Any]] = []
    for i, (boxes, found) in enumerate(zip(split.boxes, detections, strict=True)):
        images.append({"id": i + 1, "width": w, "height": h, "file_name": f"{split.stems[i]}.png"})
        for b in boxes:
            bw, bh = float(b[3] - b[1]), float(b[4] - b[2])
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": 1,
                         "bbox": [float(b[1]), float(b[2]), bw, bh], "area": bw * bh, "iscrowd": 0})
        for x1, y1, x2, y2, s in found:
            dets.append({"image_id": i + 1, "category_id": 1, "bbox": [x1, y1, x2 - x1, y2 - y1], "score": s})
    m = coco_metrics({"images": images, "annotations": anns, "categories": [{"id": 1, "name": "target"}]}, dets)
    return {"map50": float("nan") if m["map50"] is None else m["map50"],
            "map50_95": float("nan") if m["map50_95"] is None else m["map50_95"]}


def lr_at(step: int, total: int, cfg: DetectorTrainConfig) -> float:
    """Linear warm-up over ``warmup_steps``, then cosine from ``lr`` to ``lr * lr_final_fraction``."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    t = (step - cfg.warmup_steps) / max(1, total - cfg.warmup_steps)
    lo = cfg.lr * cfg.lr_final_fraction
    return lo + (cfg.lr - lo) * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def build_model(cfg_text: str, seed: int) -> DarknetYolo:
    """The network of ``cfg_text`` with PyTorch's default init (seeded) and the objectness bias prior."""
    torch.manual_seed(seed)
    model = DarknetYolo(DarknetCfg(cfg_text, source="model.cfg"))
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.momentum = TRAIN_BN_MOMENTUM
    heads = {h.input_index for h in model.cfg.yolo_heads}
    with torch.no_grad():
        for blk, spec in zip(model.conv_blocks(), model.cfg.convs, strict=True):
            if spec.index in heads:
                head = next(h for h in model.cfg.yolo_heads if h.input_index == spec.index)
                bias = blk.conv.bias.view(head.n_anchors, 5 + head.classes)  # type: ignore[union-attr]
                bias.zero_()
                bias[:, 4] = OBJ_BIAS_INIT
    return model


def _optimizer(model: DarknetYolo, cfg: DetectorTrainConfig) -> torch.optim.Optimizer:
    decay = [b.conv.weight for b in model.conv_blocks()]
    ids = {id(p) for p in decay}
    rest = [p for p in model.parameters() if id(p) not in ids]
    return torch.optim.AdamW([{"params": decay, "weight_decay": cfg.weight_decay},
                              {"params": rest, "weight_decay": 0.0}], lr=cfg.lr, fused=True)


def _save_checkpoint(path: Path, model: DarknetYolo, opt: torch.optim.Optimizer, epoch: int, batch: int, step: int,
                     rows: list[dict[str, Any]], running: dict[str, float]) -> None:
    state = {"model": model.state_dict(), "optim": opt.state_dict(), "epoch": epoch, "batch": batch, "step": step,
             "rows": json.dumps(rows), "running": json.dumps(running)}
    with atomic_open(path, "wb") as fh:
        torch.save(state, fh)


def check_run_folder(out: Path, resume: bool) -> None:
    """Refuse to overwrite a run, and refuse to resume what is no run."""
    if resume:
        if not (out / "config.json").is_file() or not (out / CHECKPOINT).is_file():
            raise ValueError(f"--resume {out}: not a detector training run (no config.json and {CHECKPOINT}); "
                             f"start one without --resume")
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"--out {out} already exists; pass --resume to continue that run, or choose a new folder")


def train_detector(cfg: DetectorTrainConfig, out: str | os.PathLike[str], *, resume: bool = False,
                   progress: bool = False, on_step: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Train (or resume) a run; returns the summary.

    Args:
        cfg: the run's configuration (ignored on resume except for a mismatch check: the run's own config wins).
        out: the run folder.
        resume: continue the run in ``out`` from its last checkpoint.
        progress: show a tqdm bar.
        on_step: called with the global step after every optimiser step (tests use it to kill a run).

    Raises:
        ValueError: bad dataset, an existing run without ``resume``, a folder that is no run with it.
    """
    run = Path(out)
    check_run_folder(run, resume)
    if resume:
        cfg = DetectorTrainConfig.from_dict(json.loads((run / "config.json").read_text(encoding="utf-8")))
    torch.set_num_threads(cfg.torch_threads)
    manifest = read_manifest(cfg.data)
    classes = len(manifest["classes"])
    train = load_split(cfg.data, cfg.input_kind, "train", classes, limit=cfg.train_limit)
    val = load_split(cfg.data, cfg.input_kind, "val", classes, limit=cfg.val_limit)
    if resume:
        cfg_text = (run / "model.cfg").read_text(encoding="utf-8")
    else:
        anchors = fit_anchors(train, cfg)
        cfg_text = trained_cfg_text(anchors, CHANNELS[cfg.input_kind], classes, cfg.width, cfg.height)
        run.mkdir(parents=True, exist_ok=True)
        write_json_atomic(run / "config.json", dataclasses.asdict(cfg))
        write_text_atomic(run / "model.cfg", cfg_text)
    model = build_model(cfg_text, cfg.seed)
    fmt = torch.channels_last if cfg.channels_last else torch.contiguous_format
    model = model.to(memory_format=fmt)  # type: ignore[call-overload]  # torch's stubs omit memory_format
    layout: YoloLayout = model.cfg.layout(cfg.width, cfg.height)
    opt = _optimizer(model, cfg)
    n_batches = len(train) // cfg.batch or 1
    total = n_batches * cfg.epochs
    epoch, batch_i, step = 0, 0, 0
    rows: list[dict[str, Any]] = []
    running = {"loss": 0.0, "box": 0.0, "obj": 0.0, "cls": 0.0, "seconds": 0.0}
    if resume:
        state = torch.load(run / CHECKPOINT, weights_only=True)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optim"])
        epoch, batch_i, step = int(state["epoch"]), int(state["batch"]), int(state["step"])
        rows, running = json.loads(state["rows"]), json.loads(state["running"])
    writer: Any = None
    if cfg.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(run / "tb"), purge_step=step if resume else None)
    bar: Any = None
    if progress:
        bar = JobProgress(f"train-detector {cfg.input_kind}", total, "batches", initial=step)
    model.train()
    wh = (cfg.width, cfg.height)
    try:
        while epoch < cfg.epochs:
            order = np.random.default_rng([cfg.seed, epoch]).permutation(len(train))
            while batch_i < n_batches:
                t0 = time.perf_counter()
                idx = order[batch_i * cfg.batch:(batch_i + 1) * cfg.batch]
                x, boxes = make_batch(train, idx, cfg, np.random.default_rng([cfg.seed, epoch, batch_i]))
                for g in opt.param_groups:
                    g["lr"] = lr_at(step, total, cfg)
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.precision == "bf16"):
                    outs = model(x.contiguous(memory_format=fmt))
                targets = assign(boxes, layout.heads, *wh, iou_thresh=IOU_THRESH)
                gts = [torch.from_numpy(b[:, 1:5]) for b in boxes]
                loss, parts = yolo_loss(outs, targets, gts, layout.heads, *wh, cfg.gains)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                step += 1
                batch_i += 1
                running["loss"] += float(loss.detach())
                for k, v in parts.items():
                    running[k] += v
                running["seconds"] += time.perf_counter() - t0
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(epoch=epoch, loss=f"{float(loss.detach()):.3f}")
                if writer is not None:
                    writer.add_scalar("train/loss", float(loss.detach()), step)
                if cfg.checkpoint_every and batch_i % cfg.checkpoint_every == 0 and batch_i < n_batches:
                    _save_checkpoint(run / CHECKPOINT, model, opt, epoch, batch_i, step, rows, running)
                if on_step is not None:
                    on_step(step)
            metrics = coco_map(val, detections_for_split(model, val, cfg))
            row = {"epoch": epoch, "step": step, **{k: running[k] / n_batches for k in ("loss", "box", "obj", "cls")},
                   "lr": lr_at(step - 1, total, cfg), "val_map50": metrics["map50"],
                   "val_map50_95": metrics["map50_95"], "seconds": running["seconds"]}
            rows.append(row)
            if writer is not None:
                for k in ("loss", "box", "obj", "cls", "val_map50", "val_map50_95"):
                    writer.add_scalar(f"epoch/{k}", row[k], epoch)
                writer.flush()
            epoch, batch_i = epoch + 1, 0
            running = dict.fromkeys(running, 0.0)
            _save_checkpoint(run / CHECKPOINT, model, opt, epoch, batch_i, step, rows, running)
            _write_csv(run / "log.csv", rows)
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
    return finish_run(run, model, cfg, rows, train)


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(LOG_FIELDS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: r[k] for k in LOG_FIELDS})
    write_text_atomic(path, buf.getvalue())


def dataset_sha256(data_dir: str | os.PathLike[str]) -> str:
    """sha256 of the dataset's manifest.json (it lists every file's sha256: this one names the whole dataset)."""
    return sha256_file(Path(data_dir) / "manifest.json")


def finish_run(run: Path, model: DarknetYolo, cfg: DetectorTrainConfig, rows: list[dict[str, Any]],
               train: DetectSplit) -> dict[str, Any]:
    """Export the final model (darknet ``.weights`` + ONNX, both with sidecars) and write ``summary.json``."""
    weights = model.save_darknet_weights(run / "model.weights", seen=rows[-1]["step"] * cfg.batch if rows else 0)
    ds_sha = dataset_sha256(cfg.data)
    fields = {"trained": True, "dataset": portable_path(cfg.data), "dataset_manifest_sha256": ds_sha,
              "input_kind": cfg.input_kind, "source_run": portable_path(run)}
    _write_sidecar(weights, "darknet-weights", run / "model.cfg", {"param_count": model.cfg.param_count, **fields})
    onnx_path = export_onnx_file(run / "model.cfg", weights, run / "model.onnx", dynamic_size=True)
    g = _geometry(train, cfg)
    net_boxes = np.concatenate([boxes_to_network(b, g) for b in train.boxes if len(b)])
    anchors = np.concatenate([h.anchors for h in model.cfg.yolo_heads])
    results = {"epochs": len(rows), "train_seconds": sum(r["seconds"] for r in rows),
               "final": rows[-1] if rows else None, "dataset_manifest_sha256": ds_sha,
               "weights": str(weights), "onnx": str(onnx_path), "anchors": anchors.tolist(),
               "anchor_fit_mean_iou": mean_best_iou(net_boxes[:, 3:5] - net_boxes[:, 1:3], anchors)}
    write_json_atomic(run / "summary.json", result_record("detector-train", results, config=dataclasses.asdict(cfg),
                                                          seed=cfg.seed))
    return results


def evaluate_onnx(path: str | os.PathLike[str], cfg: DetectorTrainConfig, split: str = "test") -> dict[str, Any]:
    """THE test mAP of an ONNX detector file (``ldvrl_bench.yolo.coco_eval``, what ``ldvrl-bench eval-detector``
    reports) on ``split`` of ``cfg.data``, through ``OnnxYoloDetector`` (ORT)."""
    data = coco_eval.load_split(cfg.data, split, cfg.input_kind)
    det = OnnxYoloDetector(path, size=(cfg.width, cfg.height), conf_threshold=0.001, intra_op_threads=1)
    m = coco_eval.evaluate_detector(det, data)
    return {"map50": m["map50"], "map50_95": m["map50_95"], "split": split, "input_kind": cfg.input_kind,
            "n_images": m["n_images"], "file": portable_path(path),
            "evaluator": "ldvrl_bench.yolo.coco_eval (pycocotools)"}


def train_step_ms_per_image(input_kind: str = "rgb", precision: str = "bf16", channels_last: bool = True,
                            batch: int = 32, repeats: int = 6, width: int = DEFAULT_SIZE[0],
                            height: int = DEFAULT_SIZE[1]) -> float:
    """Median ms per image of one forward + backward + AdamW step of the trained YOLOv4-tiny (random input,
    a squared-output stand-in loss), on the current torch threads: the budget number of docs/detectors.md.

    The first two steps (allocation, oneDNN kernel choice) are not counted.
    """
    anchors = np.array([[8, 8], [14, 8], [11, 11], [15, 12], [21, 13], [34, 22]], dtype=float)
    model = build_model(trained_cfg_text(anchors, CHANNELS[input_kind], 1, width, height), 0)
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    model = model.to(memory_format=fmt)  # type: ignore[call-overload]
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, fused=True)
    x = torch.rand(batch, CHANNELS[input_kind], height, width).contiguous(memory_format=fmt)
    times = []
    for _ in range(repeats + 2):
        t0 = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
            outs = model(x)
        loss = sum(o.float().square().mean() for o in outs)
        opt.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[union-attr]
        opt.step()
        times.append((time.perf_counter() - t0) * 1000.0 / batch)
    return float(np.median(times[2:]))
