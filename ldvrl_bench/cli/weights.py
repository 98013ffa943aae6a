"""`ldvrl-bench weights ...`: the shipped cfgs, seeded YOLO weights, their ONNX export and file checks."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from ldvrl_bench.cli.options import named_files
from ldvrl_runtime.cli_errors import CommandFailure
from ldvrl_runtime.detectors.model_files import regenerate_command

weights_app = typer.Typer(no_args_is_help=True,
                          help="Model files: the shipped ones, YOLO cfgs, seeded (untrained) darknet weights, ONNX "
                               "export, checks. Agent models are derived under `ldvrl-bench agent`.")


@weights_app.command("init")
def init(
    cfg: Path = typer.Option(..., help="Darknet .cfg the weights are for (e.g. weights/yolov4-tiny-1cls-rgb.cfg)."),
    seed: int = typer.Option(0, min=0, help="RNG seed: the same seed gives the same bytes."),
    out: Path = typer.Option(..., help="Destination .weights (a sidecar <out>.manifest.json is written too)."),
    force: bool = typer.Option(False, help="Replace an existing --out (even one whose sidecar says it is trained)."),
) -> None:
    """Write seeded, UNTRAINED darknet weights for latency work, with a sidecar manifest.

    The sidecar records sha256, cfg (and its sha256), seed and "trained": false, so these weights are
    never mistaken for a trained detector.
    """
    from ldvrl_bench.yolo.files import init_weights_file
    from ldvrl_runtime.detectors.model_files import read_sidecar
    from ldvrl_runtime.fileio import check_new_file

    side = read_sidecar(out) if out.is_file() else None
    if side and side.get("trained") and not force:
        raise ValueError(f"{out} holds trained weights (its sidecar says so); pass --force to overwrite")
    check_new_file(out, force=force)
    with named_files():
        path = init_weights_file(cfg, seed, out)
    typer.echo(f"wrote {path} ({path.stat().st_size} bytes, seed {seed}, untrained) and {path.name}.manifest.json")


@weights_app.command("cfgs")
def cfgs(
    out: Path = typer.Option(Path("weights"), help="Folder for the cfgs and manifest.json."),
    check: bool = typer.Option(False, help="Do not write: fail if the folder differs from what would be written."),
) -> None:
    """Write the 8 shipped cfgs (YOLOv4-tiny, YOLOv4 x 1/80 classes x depth/RGB) and manifest.json."""
    import tempfile

    from ldvrl_bench.yolo.cfgs import write_shipped_cfgs

    if out.exists() and not out.is_dir():
        raise ValueError(f"--out must be a folder, but {out} is a file")
    if not check:
        written = write_shipped_cfgs(out)
        typer.echo(f"wrote {len(written)} cfgs and {out / 'manifest.json'}")
        return
    with tempfile.TemporaryDirectory() as tmp:
        fresh = write_shipped_cfgs(tmp)
        stale = [n for n in [*fresh, "manifest.json"]
                 if not (out / n).is_file() or (out / n).read_bytes() != (Path(tmp) / n).read_bytes()]
    if stale:
        raise CommandFailure(f"{out} is stale: {', '.join(stale)} differ; run "
                             f"`{regenerate_command('cfgs', folder=out)}`")
    typer.echo(f"{out}: {len(fresh)} cfgs and manifest.json are up to date")


@weights_app.command("export-onnx")
def export_onnx_cmd(
    cfg: Path = typer.Option(..., help="Darknet .cfg."),
    weights: Path = typer.Option(..., help="Darknet .weights for the cfg."),
    out: Path = typer.Option(..., help="Destination .onnx (a sidecar manifest is written too)."),
    size: str | None = typer.Option(None, help="Fixed input size WxH (default: the cfg's [net] size)."),
    dynamic_size: bool = typer.Option(False, "--dynamic-size", help="Symbolic input height/width (any size)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out."),
) -> None:
    """Export darknet cfg + weights to ONNX (opset 18), raw head outputs, cfg embedded in the metadata."""
    from ldvrl_bench.yolo.files import export_onnx_file
    from ldvrl_runtime.detectors.yolo_layout import parse_size
    from ldvrl_runtime.fileio import check_new_file

    wh = parse_size(size) if size else None
    if wh and dynamic_size:
        raise ValueError("--size and --dynamic-size are exclusive")
    check_new_file(out, force=force)
    with named_files():
        path = export_onnx_file(cfg, weights, out, size=wh, dynamic_size=dynamic_size)
    typer.echo(f"wrote {path} ({path.stat().st_size} bytes)")


@weights_app.command("verify")
def verify(
    path: Path = typer.Argument(..., help="A model file: .weights (with --cfg), .cfg, .onnx (YOLO or policy) or .pt."),
    cfg: Path | None = typer.Option(None, help="The cfg a .weights file must match."),
) -> None:
    """Check a model file: git-LFS pointer, sha256 vs sidecar and folder manifest, and what it holds.

    .weights: size vs its cfg; .cfg: parses; .onnx: a YOLO export (its embedded cfg) or an exported policy
    (the runtime's model contract); .pt: a shipped torch model (checked without loading it).
    """
    from ldvrl_runtime.detectors.darknet_cfg import DarknetCfg, check_weights_file
    from ldvrl_runtime.detectors.model_files import check_not_pointer, verify_model_file

    with named_files():
        if not path.is_file() and not path.is_symlink():
            raise FileNotFoundError(f"model file not found: {path}")
        if path.suffix == ".onnx":
            info = _verify_onnx(path)
        elif path.suffix == ".cfg":
            c = DarknetCfg.from_file(path)
            check = verify_model_file(path, regenerate_command("cfgs", folder=path.parent))
            info = {"file": str(path), "kind": "darknet-cfg", "layers": len(c.layers), "classes": c.classes,
                    "channels": c.channels, "param_count": c.param_count, "sha256": check["sha256"],
                    "in_manifest": check["dir_manifest"]}
        elif path.suffix == ".pt":
            hint = f"git checkout -- {path} (or ship the model again from its run)"
            check_not_pointer(path, "a torch model", hint)
            check = verify_model_file(path, hint)
            info = {"file": str(path), "kind": "torch-model", "sha256": check["sha256"],
                    "in_manifest": check["dir_manifest"], "sidecar": check["sidecar"] is not None}
        else:
            if cfg is None:
                raise ValueError(f"--cfg is required to verify {path} as darknet weights (.weights; other kinds: "
                                 ".cfg, .onnx, .pt)")
            c = DarknetCfg.from_file(cfg)
            header = check_weights_file(path, c)
            check = verify_model_file(path, regenerate_command("weights", cfg=cfg, path=path))
            info = {"file": str(path), "kind": "darknet-weights", "cfg": str(cfg), "param_count": c.param_count,
                    "header": f"{header.major}.{header.minor}.{header.revision}", "seen": header.seen,
                    "sha256": check["sha256"], "sidecar": check["sidecar"] is not None, "trained": check["trained"]}
    typer.echo(json.dumps(info, indent=2))


def _verify_onnx(path: Path) -> dict[str, object]:
    """A YOLO export (``ldvrl.darknet_cfg`` metadata) or an exported policy (``ldvrl.format``), each by its loader."""
    from ldvrl_runtime.detectors.model_files import check_not_pointer
    from ldvrl_runtime.detectors.onnx_yolo import META_CFG, OnnxYoloDetector
    from ldvrl_runtime.ort_session import open_session, session_options

    check_not_pointer(path, "an ONNX model", regenerate_command("onnx", path=path))
    meta = open_session(path, session_options()).get_modelmeta().custom_metadata_map
    if META_CFG in meta:
        det = OnnxYoloDetector(path)
        return {"file": str(path), "kind": "yolo-onnx", "size": f"{det.net_w}x{det.net_h}",
                "fixed_input_size": det.fixed_size, "classes": det.cfg.classes, "trained": det.trained,
                "sha256": det.file_check["sha256"]}
    from ldvrl_runtime.detectors.onnx_ultralytics import OnnxUltralyticsDetector, is_ultralytics_metadata

    if is_ultralytics_metadata(dict(meta)):  # train-detector --arch yolo11n|yolov8n
        udet = OnnxUltralyticsDetector(path)
        return {"file": str(path), "kind": "ultralytics-onnx", "arch": udet.arch, "size": f"{udet.net_w}x{udet.net_h}",
                "fixed_input_size": udet.fixed_size, "classes": udet.layout.classes, "trained": udet.trained,
                "sha256": udet.file_check["sha256"]}
    if "ldvrl.format" in meta:
        from ldvrl_runtime.policy import OnnxPolicy

        return {"file": str(path), "kind": "policy-onnx", **OnnxPolicy(path).describe()}
    raise ValueError(f"{path} is an ONNX model without ldvrl metadata: neither a YOLO export "
                     f"(`{regenerate_command('onnx', path=path)}`) nor an exported policy (`ldvrl-bench export`)")


@weights_app.command("ensure")
def ensure(
    arch: str = typer.Option("yolov4-tiny", help="yolov4-tiny or yolov4."),
    classes: int = typer.Option(1, help="1 or 80."),
    input_kind: str = typer.Option("rgb", "--input", help="depth or rgb."),
    seed: int = typer.Option(0, min=0, help="Weights seed."),
) -> None:
    """Generate (if missing or stale) seeded weights + ONNX for a shipped cfg in the cache (see `weights shipped`)."""
    from ldvrl_bench.yolo.cfgs import ARCHITECTURES, CLASS_COUNTS
    from ldvrl_bench.yolo.files import ensure_model

    if arch not in ARCHITECTURES:
        raise ValueError(f"--arch must be one of {', '.join(ARCHITECTURES)}, got {arch!r}")
    if classes not in CLASS_COUNTS:
        raise ValueError(f"--classes must be one of {', '.join(map(str, CLASS_COUNTS))} (the shipped cfgs), "
                         f"got {classes}")
    with named_files():
        files = ensure_model(arch, classes, input_kind, seed=seed)
    typer.echo(json.dumps({"cfg": str(files.cfg), "weights": str(files.weights), "onnx": str(files.onnx)}, indent=2))


@weights_app.command("shipped")
def shipped(
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of lines."),
) -> None:
    """List the shipped model files (cfgs, the trained DQN, manifest.json) and where they are, and the cache.

    From a source checkout they are its weights/ folder; from an installed package, the copy the wheel
    installed (<prefix>/share/ldvrl-bench/weights). Generated files (seeded YOLO weights, ONNX exports) go to
    the cache: $LDVRL_CACHE_DIR, else $XDG_CACHE_HOME/ldvrl-bench, else ~/.cache/ldvrl-bench.
    """
    from ldvrl_runtime import paths

    folder = paths.weights_dir()
    if not folder.is_dir():
        raise CommandFailure(f"the shipped weights folder {folder} does not exist (a broken install?)")
    files = {p.name: str(p) for p in sorted(folder.iterdir()) if p.is_file()}
    if as_json:
        typer.echo(json.dumps({"weights_dir": str(folder), "datasets_dir": str(paths.datasets_dir()),
                               "cache_dir": str(paths.cache_dir()), "files": files}, indent=2))
        return
    typer.echo(f"shipped: {folder}")
    for path in files.values():
        typer.echo(f"  {path}")
    typer.echo(f"datasets: {paths.datasets_dir()}")
    typer.echo(f"cache (generated files): {paths.cache_dir()}")
