"""`ldvrl-bench eval-detector`: COCO mAP of a YOLO model file on a split of a detection dataset."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from ldvrl_runtime.cli_errors import UsageError

#: Model-file suffixes and the backend that reads each (through the runtime's detector registry).
MODEL_BACKENDS = {".weights": "opencv", ".onnx": "ort"}


def model_files(weights: Path, cfg: Path | None) -> tuple[str, Path | None]:
    """(backend, cfg) of a model file: ``.weights`` -> OpenCV DNN with its cfg (default: same name, ``.cfg``),
    ``.onnx`` -> ONNX Runtime (the export carries its cfg).

    Raises:
        UsageError: an unknown suffix, a missing file, a ``.weights`` without a cfg, a cfg given with an ``.onnx``.
    """
    backend = MODEL_BACKENDS.get(weights.suffix)
    if backend is None:
        raise UsageError(f"--weights {weights}: expected a darknet .weights or an .onnx file")
    if not weights.is_file():
        raise UsageError(f"--weights {weights} does not exist")
    if backend == "ort":
        if cfg is not None:
            raise UsageError("--cfg goes with a .weights file; an .onnx model carries its cfg")
        return backend, None
    cfg = cfg if cfg is not None else weights.with_suffix(".cfg")
    if not cfg.is_file():
        raise UsageError(f"--weights {weights} needs its darknet cfg: {cfg} does not exist; pass --cfg")
    return backend, cfg


def model_input_kind(weights: Path, cfg: Path | None) -> str:
    """What a model reads, from its input channels: 1 -> "depth", 3 -> "rgb" (the cfg's, or the ONNX input's)."""
    if cfg is not None:
        from ldvrl_runtime.detectors.darknet_cfg import DarknetCfg

        channels = DarknetCfg.from_file(cfg).channels
    else:
        from ldvrl_runtime.ort_session import open_session, session_options

        try:
            channels = open_session(weights, session_options()).get_inputs()[0].shape[1]
        except Exception as e:  # onnxruntime raises its own types for a damaged file
            raise ValueError(f"--weights {weights} is not a readable ONNX model ({type(e).__name__})") from None
    kinds = {1: "depth", 3: "rgb"}
    if channels not in kinds:
        raise ValueError(f"--weights {weights}: {channels} input channels; a YOLO reads 1 (depth) or 3 (rgb)")
    return kinds[channels]


def model_detector(weights: Path, cfg: Path | None, input_kind: str | None, size: tuple[int, int],
                   conf: float, max_depth_m: float, threads: int = 1) -> Any:
    """A YOLO detector for a ``.weights`` (+ its cfg: OpenCV DNN) or ``.onnx`` (ONNX Runtime) file, built by the
    runtime's registry. The input kind is the model's own; ``input_kind``, when given, must agree with it.

    Raises:
        UsageError: see ``model_files``; ``input_kind`` disagrees with the model.
        ValueError: a damaged model, or a ``.weights`` that does not match its cfg (the registry's message).
    """
    from ldvrl_runtime.detectors.registry import DetectorOptions, build_detector

    backend, cfg = model_files(weights, cfg)
    reads = model_input_kind(weights, cfg)
    if input_kind is not None and input_kind != reads:
        raise UsageError(f"--input {input_kind}: {weights} reads {reads} frames (its input channels)")
    opts = DetectorOptions(input_kind=reads, backend=backend, size=size, threads=threads, conf_threshold=conf,
                           onnx=str(weights) if backend == "ort" else None, cfg=None if cfg is None else str(cfg),
                           weights=str(weights) if backend == "opencv" else None, max_depth_m=max_depth_m)
    family = ultralytics_arch(weights) if backend == "ort" else None
    return build_detector(family or "yolov4-tiny", opts)


def ultralytics_arch(onnx_path: Path) -> str | None:
    """The registry name of an Ultralytics ONNX export (its ``ldvrl.arch`` metadata, else ``yolo11n``: YOLOv8 and
    YOLO11 exports decode alike), or None for any other ONNX file (a darknet YOLO export)."""
    from ldvrl_runtime.detectors.onnx_ultralytics import META_ARCH, is_ultralytics_metadata, onnx_metadata
    from ldvrl_runtime.detectors.registry import ULTRALYTICS_ARCHS

    meta = onnx_metadata(onnx_path)
    if not is_ultralytics_metadata(meta):
        return None
    arch = meta.get(META_ARCH)
    return arch if arch in ULTRALYTICS_ARCHS else ULTRALYTICS_ARCHS[0]


def eval_detector(
    weights: Path = typer.Option(..., help="The model: a darknet .weights (with its cfg) or an .onnx export."),
    data: Path = typer.Option(..., help="A detection dataset folder (`ldvrl-bench dataset detect`)."),
    split: str = typer.Option("test", help="train, val or test (test = worlds never trained on)."),
    input_kind: str | None = typer.Option(None, "--input", help="rgb or depth; default: what the model reads."),
    cfg: Path | None = typer.Option(None, help="The darknet cfg of a .weights file (default: same name, .cfg)."),
    size: str = typer.Option("128x96", help="Network input WxH, a multiple of 32 (128x72 frames are padded)."),
    conf: float = typer.Option(0.001, min=0.0, max=1.0, help="Score threshold: low, so that AP sees every score."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON (map50, map50_95, provenance)."),
    out: Path | None = typer.Option(None, help="Also write the JSON result to this file (a new file, or --force)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """COCO mAP@0.5 and mAP@0.5:0.95 (pycocotools) of a YOLO on one split of a detection dataset.

    The model runs through the runtime's detector registry (OpenCV DNN for .weights, ONNX Runtime for .onnx),
    one frame at a time as in flight; area buckets are re-cut for 128x72 frames (docs/detectors.md).
    """
    from ldvrl_bench.yolo.coco_eval import evaluate_detector, load_split
    from ldvrl_runtime.detectors.model_files import sha256_file
    from ldvrl_runtime.detectors.yolo_layout import parse_size
    from ldvrl_runtime.fileio import check_new_file, write_json_atomic
    from ldvrl_runtime.provenance import result_record

    if out is not None:
        check_new_file(out, force=force)
    if input_kind is not None and input_kind not in ("rgb", "depth"):
        raise UsageError(f"--input must be rgb or depth, got {input_kind!r}")
    net_size = parse_size(size)
    backend, cfg = model_files(weights, cfg)
    ds = load_split(data, split, input_kind or model_input_kind(weights, cfg))
    det = model_detector(weights, cfg, input_kind, net_size, conf, ds.max_depth_m)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(ds.gt["images"]), desc=f"eval {split}", unit="img", dynamic_ncols=True)
    try:
        metrics = evaluate_detector(det, ds, progress=None if bar is None else bar.update)
    finally:
        if bar is not None:
            bar.close()
    used_cfg = getattr(det.layout, "source", None)
    config = {"weights": str(weights), "cfg": used_cfg, "data": str(data), "split": split,
              "input": ds.kind, "size": list(net_size), "conf_threshold": conf}
    prov = result_record("eval-detector", None, config=config)
    prov.pop("results")
    manifest = json.loads(ds.manifest_path.read_text(encoding="utf-8"))
    record = {"map50": metrics["map50"], "map50_95": metrics["map50_95"], "split": split, "input": ds.kind,
              "n_images": metrics["n_images"], "n_targets": metrics["n_targets"], "weights": str(weights),
              "weights_sha256": sha256_file(weights), "backend": backend,
              "dataset": str(data), "dataset_manifest_sha256": sha256_file(ds.manifest_path),
              "dataset_content_sha256": manifest.get("content_sha256"), "metrics": metrics, "provenance": prov}
    if out is not None:
        write_json_atomic(out, record)
    if as_json:
        typer.echo(json.dumps(record, indent=2, default=str))
        return

    def fmt(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.4f}"

    typer.echo(f"{weights.name} on {data} {split} ({ds.kind}, {metrics['n_images']} images, "
               f"{metrics['n_targets']} targets): mAP@0.5 {fmt(metrics['map50'])}, mAP@0.5:0.95 "
               f"{fmt(metrics['map50_95'])}, AR@100 {fmt(metrics['ar100'])}")
    for src, m in metrics["by_source"].items():
        typer.echo(f"  {src}: {m['n_images']} images, {m['n_targets']} targets: mAP@0.5 {fmt(m['map50'])}, "
                   f"mAP@0.5:0.95 {fmt(m['map50_95'])}")
