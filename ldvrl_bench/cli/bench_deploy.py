"""`ldvrl-bench bench pipeline` and `bench quantize`: what one deployed decision costs (registered in bench.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from ldvrl_bench.cli.options import use_threads
from ldvrl_runtime.fileio import check_new_folder


def _csv_list(text: str | None, what: str) -> list[str] | None:
    if text is None:
        return None
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise ValueError(f"{what} must be a comma-separated list, got {text!r}")
    return items


def pipeline_cmd(
    as_json: bool = typer.Option(False, "--json", help="Print {\"pipelines\": [...], ...} as JSON."),
    out: Path | None = typer.Option(None, "--out", help="Write pipeline.{json,csv,md,png} into this directory."),
    threads: int = typer.Option(1, min=1, help="Threads for torch, ONNX Runtime (intra-op) and OpenCV."),
    pipelines: str | None = typer.Option(None, help="Comma-separated subset: proposed, alternative, conventional, "
                                                    "proposed-lstm, proposed-rgb (default: all)."),
    backends: str = typer.Option("ort,torch", help="Policy backends: ort, torch."),
    detector_backends: str = typer.Option("ort,opencv", help="YOLO backends: ort, opencv."),
    min_time: float = typer.Option(2.0, min=0.0, help="Timed seconds per row (over all rounds)."),
    rounds: int = typer.Option(4, min=1, help="Alternating rounds (rows take turns; samples pooled)."),
    floor: bool = typer.Option(True, "--floor/--no-floor", help="Measure the GEMM/bandwidth floor too."),
    seed: int = typer.Option(0, min=0, help="Seed of the untrained networks and YOLO weights."),
    force: bool = typer.Option(False, "--force", help="Write into an --out folder that already holds files."),
) -> None:
    """Time one tracking decision (5 frames in, action out) for each pipeline of the paper's Fig. 1, on ONNX
    Runtime and torch eager, with per-stage latency and this CPU's floor. Networks are untrained (latency only)."""
    threads = use_threads(threads)
    from ldvrl_bench.bench.pipeline import PipelineTiming, pipeline_rows, run_pipeline_bench, write_outputs
    from ldvrl_runtime.provenance import result_record

    if out is not None:
        check_new_folder(out, force=force)
    rows = pipeline_rows(_csv_list(pipelines, "--pipelines"), _csv_list(backends, "--backends") or [],
                         _csv_list(detector_backends, "--detector-backends"))
    timing = PipelineTiming(min_time_s=min_time, rounds=rounds)
    say = None if as_json else (lambda line: typer.echo(line, err=True))
    res = run_pipeline_bench(rows, threads=threads, timing=timing, seed=seed, floor=floor, progress=say)
    command = "ldvrl-bench bench pipeline " + " ".join(sys.argv[3:]) if len(sys.argv) > 3 else \
        "ldvrl-bench bench pipeline"
    record = result_record("bench-pipeline", res, config={"threads": threads, "timing": res["timing"],
                                                          "rows": [r["label"] for r in res["pipelines"]],
                                                          "command": command}, seed=seed)
    if out is not None:
        write_outputs(out, record)
    if as_json:
        slim = {**res, "pipelines": [{k: v for k, v in r.items() if k != "samples_ms"} for r in res["pipelines"]],
                "machine": record["machine"], "versions": record["versions"]}
        typer.echo(json.dumps(slim, indent=2))
        return
    from ldvrl_bench.bench.pipeline import markdown_table

    typer.echo(res["note"])
    typer.echo(markdown_table(res["pipelines"]))
    for k, v in res["ratios"].items():
        if v is not None:
            typer.echo(f"{k}: {v:.2f}")
    if out is not None:
        typer.echo(f"wrote {out}/pipeline.{{json,csv,md,png}}")


def quantize_cmd(
    model: Path | None = typer.Option(None, "--model", help="The exported fp32 policy (.onnx; default: the "
                                                           "shipped weights/dqn.onnx)."),
    run: Path | None = typer.Option(None, "--run", help="Its source model, which flies the env to record the "
                                                        "calibration and held-out states (default: the shipped "
                                                        "weights/dqn-depth-stack.pt)."),
    calib_states: int = typer.Option(300, min=1, help="Calibration states (static int8)."),
    test_states: int = typer.Option(300, min=1, help="Held-out states (agreement with fp32; other episodes)."),
    threads: int = typer.Option(1, min=1, help="ONNX Runtime intra-op threads."),
    min_time: float = typer.Option(2.0, min=0.0, help="Timed seconds per variant."),
    out: Path | None = typer.Option(None, "--out", help="Write the result record (quantize.json) into this directory."),
    models_out: Path | None = typer.Option(None, "--models-out", help="Keep the variants' .onnx files here."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    force: bool = typer.Option(False, "--force", help="Write into --out / --models-out folders that hold files."),
) -> None:
    """int8 (static QDQ, calibrated on recorded states; dynamic), fp16 and bf16 variants of the policy beside fp32:
    latency on one decision and action agreement with fp32 on held-out recorded states."""
    threads = use_threads(threads)
    from ldvrl_bench.bench.quantize import run_quantize
    from ldvrl_runtime.paths import shipped_file
    from ldvrl_runtime.provenance import result_record, write_json_atomic

    model = model if model is not None else shipped_file("dqn.onnx")
    run = run if run is not None else shipped_file("dqn-depth-stack.pt")
    for folder, option in ((out, "--out"), (models_out, "--models-out")):
        if folder is not None:
            check_new_folder(folder, force=force, option=option)
    res = run_quantize(model, run, calib_states=calib_states, test_states=test_states, threads=threads,
                       min_time_s=min_time, out_dir=models_out)
    record = result_record("bench-quantize", res, config={"model": str(model), "run": str(run), "threads": threads,
                                                          "calib_states": calib_states, "test_states": test_states})
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(out / "quantize.json", record)
    if as_json:
        typer.echo(json.dumps(res, indent=2))
        return
    for v in res["variants"]:
        if v.get("error"):
            typer.echo(f"{v['name']:>14}: failed: {v['error']}")
            continue
        typer.echo(f"{v['name']:>14}: p50 {v['p50_ms']:.3f} ms, p99 {v['p99_ms']:.3f} ms, x{v['latency_vs_fp32']:.2f} "
                   f"fp32, agreement {100 * v['agreement']:.2f}%, max |dQ| {v['max_abs_dq']:.3g}, "
                   f"{v['bytes'] / 1e6:.1f} MB")
    typer.echo(f"recommended: {res['recommended']} ({res['reason']})")
