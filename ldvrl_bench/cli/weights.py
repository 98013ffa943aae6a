"""`ldvrl-bench weights ...`: the shipped cfgs, seeded weights, ONNX export and file checks."""

from __future__ import annotations

import json
from pathlib import Path

import typer

weights_app = typer.Typer(no_args_is_help=True,
                          help="YOLO model files: cfgs, seeded (untrained) darknet weights, ONNX export.")


def _fail(exc: Exception) -> typer.Exit:
    typer.echo(f"error: {exc}", err=True)
    return typer.Exit(code=2)


@weights_app.command("init")
def init(
    cfg: Path = typer.Option(..., help="Darknet .cfg the weights are for (e.g. weights/yolov4-tiny-1cls-rgb.cfg)."),
    seed: int = typer.Option(0, min=0, help="RNG seed: the same seed gives the same bytes."),
    out: Path = typer.Option(..., help="Destination .weights (a sidecar <out>.manifest.json is written too)."),
    force: bool = typer.Option(False, help="Overwrite a file whose sidecar says it is trained."),
) -> None:
    """Write seeded, UNTRAINED darknet weights for latency work, with a sidecar manifest.

    The sidecar records sha256, cfg (and its sha256), seed and "trained": false, so these weights are
    never mistaken for a trained detector.
    """
    from ldvrl_bench.yolo.files import init_weights_file
    from ldvrl_runtime.detectors.model_files import read_sidecar

    try:
        side = read_sidecar(out) if out.exists() else None
        if side and side.get("trained") and not force:
            raise ValueError(f"{out} holds trained weights (its sidecar says so); pass --force to overwrite")
        path = init_weights_file(cfg, seed, out)
    except (ValueError, FileNotFoundError) as exc:
        raise _fail(exc) from None
    typer.echo(f"wrote {path} ({path.stat().st_size} bytes, seed {seed}, untrained) and {path.name}.manifest.json")


@weights_app.command("cfgs")
def cfgs(
    out: Path = typer.Option(Path("weights"), help="Folder for the cfgs and manifest.json."),
    check: bool = typer.Option(False, help="Do not write: fail if the folder differs from what would be written."),
) -> None:
    """Write the 8 shipped cfgs (YOLOv4-tiny, YOLOv4 x 1/80 classes x depth/RGB) and manifest.json."""
    import tempfile

    from ldvrl_bench.yolo.cfgs import write_shipped_cfgs

    if not check:
        written = write_shipped_cfgs(out)
        typer.echo(f"wrote {len(written)} cfgs and {out / 'manifest.json'}")
        return
    with tempfile.TemporaryDirectory() as tmp:
        fresh = write_shipped_cfgs(tmp)
        stale = [n for n in [*fresh, "manifest.json"]
                 if not (out / n).is_file() or (out / n).read_bytes() != (Path(tmp) / n).read_bytes()]
    if stale:
        typer.echo(f"error: {out} is stale: {', '.join(stale)} differ; run `ldvrl-bench weights cfgs --out {out}`",
                   err=True)
        raise typer.Exit(code=1)
    typer.echo(f"{out}: {len(fresh)} cfgs and manifest.json are up to date")


@weights_app.command("export-onnx")
def export_onnx_cmd(
    cfg: Path = typer.Option(..., help="Darknet .cfg."),
    weights: Path = typer.Option(..., help="Darknet .weights for the cfg."),
    out: Path = typer.Option(..., help="Destination .onnx (a sidecar manifest is written too)."),
    size: str | None = typer.Option(None, help="Fixed input size WxH (default: the cfg's [net] size)."),
    dynamic_size: bool = typer.Option(False, "--dynamic-size", help="Symbolic input height/width (any size)."),
) -> None:
    """Export darknet cfg + weights to ONNX (opset 18), raw head outputs, cfg embedded in the metadata."""
    from ldvrl_bench.yolo.files import export_onnx_file
    from ldvrl_runtime.detectors.darknet_cfg import parse_size

    try:
        wh = parse_size(size) if size else None
        if wh and dynamic_size:
            raise ValueError("--size and --dynamic-size are exclusive")
        path = export_onnx_file(cfg, weights, out, size=wh, dynamic_size=dynamic_size)
    except (ValueError, FileNotFoundError) as exc:
        raise _fail(exc) from None
    typer.echo(f"wrote {path} ({path.stat().st_size} bytes)")


@weights_app.command("verify")
def verify(
    path: Path = typer.Argument(..., help="A .weights or .onnx file."),
    cfg: Path | None = typer.Option(None, help="The cfg a .weights file must match."),
) -> None:
    """Check a model file: size vs cfg, git-LFS pointer, sha256 vs sidecar and folder manifest."""
    from ldvrl_runtime.detectors.darknet_cfg import DarknetCfg, check_weights_file
    from ldvrl_runtime.detectors.model_files import verify_model_file

    try:
        if path.suffix == ".onnx":
            from ldvrl_runtime.detectors.onnx_yolo import OnnxYoloDetector

            det = OnnxYoloDetector(path)
            info = {"file": str(path), "kind": "onnx", "size": f"{det.net_w}x{det.net_h}",
                    "fixed_input_size": det.fixed_size, "classes": det.cfg.classes, "trained": det.trained,
                    "sha256": det.file_check["sha256"]}
        else:
            if cfg is None:
                raise ValueError("--cfg is required to verify a .weights file")
            c = DarknetCfg.from_file(cfg)
            header = check_weights_file(path, c)
            check = verify_model_file(path, f"ldvrl-bench weights init --cfg {cfg} --seed 0 --out {path}")
            info = {"file": str(path), "kind": "darknet-weights", "cfg": str(cfg), "param_count": c.param_count,
                    "header": f"{header.major}.{header.minor}.{header.revision}", "seen": header.seen,
                    "sha256": check["sha256"], "sidecar": check["sidecar"] is not None, "trained": check["trained"]}
    except (ValueError, FileNotFoundError) as exc:
        raise _fail(exc) from None
    typer.echo(json.dumps(info, indent=2))


@weights_app.command("ensure")
def ensure(
    arch: str = typer.Option("yolov4-tiny", help="yolov4-tiny or yolov4."),
    classes: int = typer.Option(1, help="1 or 80."),
    input_kind: str = typer.Option("rgb", "--input", help="depth or rgb."),
    seed: int = typer.Option(0, min=0, help="Weights seed."),
) -> None:
    """Generate (if missing or stale) seeded weights + ONNX for a shipped cfg in weights/generated/."""
    from ldvrl_bench.yolo.files import ensure_model

    try:
        files = ensure_model(arch, classes, input_kind, seed=seed)
    except (ValueError, FileNotFoundError) as exc:
        raise _fail(exc) from None
    typer.echo(json.dumps({"cfg": str(files.cfg), "weights": str(files.weights), "onnx": str(files.onnx)}, indent=2))
