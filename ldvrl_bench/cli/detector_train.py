"""`ldvrl-bench train-detector`, `ship-detector`, `darknet-detector`: train, ship and regenerate YOLOv4-tiny."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import typer

from ldvrl_runtime.detectors.model_files import sidecar_path
from ldvrl_runtime.fileio import check_outputs


def train_detector(
    data: Path = typer.Option(..., "--data", help="Detection dataset folder (`ldvrl-bench dataset detect --out`)."),
    out: Path = typer.Option(..., "--out", help="Run folder, e.g. runs/NAME (never overwritten without --resume)."),
    input_kind: str = typer.Option("rgb", "--input", help="Network input: rgb or depth frames."),
    epochs: int = typer.Option(15, min=1, help="Passes over the train split (15: the shipped detectors)."),
    batch: int = typer.Option(32, min=1, help="Images per optimiser step."),
    lr: float = typer.Option(2e-3, min=0.0, help="AdamW peak learning rate (warm-up, then cosine)."),
    seed: int = typer.Option(0, min=0, help="Seed of the initial weights, anchors, shuffles and augmentation."),
    precision: str | None = typer.Option(None, help="bf16 (CPU bfloat16 autocast) or fp32 [default: bf16 where the "
                                                    "CPU has hardware bf16, else fp32]."),
    train_limit: int | None = typer.Option(None, min=1, help="Use only the first N train frames (budget)."),
    checkpoint_every: int = typer.Option(50, min=0, help="Also checkpoint every N batches within an epoch."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last checkpoint."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    arch: str = typer.Option("yolov4-tiny", "--arch", help="yolov4-tiny (ours, darknet cfg), or yolo11n / yolov8n "
                                                           "(Ultralytics; needs the ultralytics extra)."),
) -> None:
    """Train YOLOv4-tiny (1 class, k-means anchors) on a detection dataset; export .weights + ONNX.

    Writes RUN/{config.json, model.cfg, checkpoint.pt, log.csv, tb/, model.weights, model.onnx,
    summary.json}. With --resume the run's own config.json is used (the other options are ignored).
    --arch yolo11n|yolov8n trains Ultralytics' nano model instead (its own recipe; --precision,
    --checkpoint-every and --progress do not apply), offline, on the same split: RUN/{config.json,
    dataset.yaml, ultralytics/, model.onnx, summary.json} (docs/detectors.md, "Which detector to pick").
    """
    from ldvrl_runtime.detectors.registry import ULTRALYTICS_ARCHS

    if arch in ULTRALYTICS_ARCHS:
        from ldvrl_bench.yolo.data import read_manifest
        from ldvrl_bench.yolo.ultralytics_train import UltralyticsTrainConfig, train_ultralytics

        ucfg = UltralyticsTrainConfig(data=str(data), arch=arch, input_kind=input_kind, epochs=epochs, batch=batch,
                                      lr=lr, seed=seed, train_limit=train_limit)
        if not resume:
            read_manifest(data)  # a bad --data fails before --out is created
        res = train_ultralytics(ucfg, out, resume=resume)
        typer.echo(f"{out}: {res['epochs']} epochs in {res['train_seconds']:.0f} s; model.onnx written "
                   f"(score it: ldvrl-bench eval-detector --weights {out}/model.onnx --data {data})")
        return
    if arch != "yolov4-tiny":
        raise ValueError(f"--arch {arch!r}: choose yolov4-tiny, {', '.join(ULTRALYTICS_ARCHS)}")
    from ldvrl_bench.agents.common import choose_precision, slow_precision_warning
    from ldvrl_bench.yolo.train import DetectorTrainConfig
    from ldvrl_bench.yolo.train import train_detector as run_training

    if not resume:  # a resumed run keeps its own config.json
        precision, note = choose_precision("bf16", precision, what="the detector's default")
        for line in (note, slow_precision_warning(precision)):
            if line is not None:
                typer.echo(line, err=True)
    cfg = DetectorTrainConfig(data=str(data), input_kind=input_kind, epochs=epochs, batch=batch, lr=lr, seed=seed,
                              precision=precision or "bf16", train_limit=train_limit, checkpoint_every=checkpoint_every)
    if not resume:
        from ldvrl_bench.yolo.data import read_manifest

        read_manifest(data)  # a bad --data fails before --out is created
    summary = run_training(cfg, out, resume=resume, progress=progress)
    final = summary["final"] or {}
    typer.echo(f"{out}: {summary['epochs']} epochs in {summary['train_seconds']:.0f} s; val mAP@0.5 "
               f"{final.get('val_map50', float('nan')):.3f}; model.weights + model.onnx written")


def ship_detector(
    run: Path = typer.Option(..., "--run", help="A finished train-detector run folder."),
    name: str = typer.Option(..., "--name", help="File stem in weights/, e.g. yolov4-tiny-target-rgb."),
    weights_dir: Path | None = typer.Option(None, "--weights-dir", help="Destination (default: the checkout's "
                                                                         "weights/)."),
    data: Path | None = typer.Option(None, "--data", help="Dataset for the recorded test mAP (default: the run's)."),
    split: str = typer.Option("test", help="Split the recorded mAP is measured on."),
) -> None:
    """Ship a trained detector: weights/NAME.onnx (fp16 storage) + NAME.cfg, with its test mAP measured on
    the shipped file and recorded in its sidecar and weights/manifest.json."""
    from ldvrl_bench.yolo.ship import ship_detector as ship
    from ldvrl_bench.yolo.train import DetectorTrainConfig, evaluate_onnx
    from ldvrl_runtime import paths

    if not (run / "config.json").is_file():
        raise ValueError(f"--run {run} is not a detector training run (no config.json)")
    from ldvrl_runtime.detectors.registry import ULTRALYTICS_ARCHS

    run_config = json.loads((run / "config.json").read_text(encoding="utf-8"))
    if isinstance(run_config, dict) and run_config.get("arch") in ULTRALYTICS_ARCHS:  # train-detector --arch yolo11n
        from ldvrl_bench.yolo.ultralytics_train import evaluate_ultralytics_onnx, ship_ultralytics

        wd = weights_dir if weights_dir is not None else paths.weights_dir()
        shipped = ship_ultralytics(run, name, wd)
        ev = evaluate_ultralytics_onnx(shipped["onnx"], data if data is not None else run_config["data"], split)
        ship_ultralytics(run, name, wd, evaluation=ev)
        typer.echo(f"{shipped['onnx']}: {split} mAP@0.5 {ev['map50']:.3f}, mAP@0.5:0.95 {ev['map50_95']:.3f} "
                   f"({ev['evaluator']})")
        return
    cfg = DetectorTrainConfig.from_dict(json.loads((run / "config.json").read_text(encoding="utf-8")))
    wd = weights_dir if weights_dir is not None else paths.weights_dir()
    files = ship(run, name, wd)
    ds = data if data is not None else Path(cfg.data)
    evaluation = evaluate_onnx(files["onnx"], dataclasses.replace(cfg, data=str(ds)), split)
    ship(run, name, wd, evaluation=evaluation)
    typer.echo(f"{files['onnx']}: {split} mAP@0.5 {evaluation['map50']:.3f}, mAP@0.5:0.95 "
               f"{evaluation['map50_95']:.3f} ({evaluation['evaluator']})")


def darknet_detector(
    onnx: Path = typer.Option(..., "--onnx", help="A shipped detector ONNX file (weights/NAME.onnx)."),
    out: Path | None = typer.Option(None, "--out", help="Destination .weights (default: <cache>/yolo/NAME.weights, "
                                    "THE cache entry the OpenCV backend reads, refreshed in place)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out .weights and its sidecar "
                                                      "(NAME.weights.manifest.json)."),
) -> None:
    """Regenerate the darknet .weights (for OpenCV DNN, with weights/NAME.cfg) from a shipped detector ONNX."""
    from ldvrl_bench.yolo.ship import darknet_from_onnx

    if out is not None:
        if out.suffix != ".weights":
            raise ValueError(f"--out {out} must end in .weights")
        check_outputs([("--out", out, "file"), ("--out's sidecar", sidecar_path(out), "file")], force=force)
    path = darknet_from_onnx(onnx, out)
    typer.echo(f"{path} (cfg: {onnx.with_suffix('.cfg')})")
