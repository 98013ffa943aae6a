"""`ldvrl-bench detect`: detection latency on recorded simulator frames (paper Figs. 13 and 14)."""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

import typer


def detect(
    method: str = typer.Option("seg", help="seg, yolov4-tiny or yolov4."),
    input_kind: str = typer.Option("depth", "--input", help="depth or rgb (YOLO input; seg reads the mask)."),
    size: str = typer.Option("128x96", help="Network input WxH, multiple of 32 (128x72 frames are padded)."),
    threads: int | None = typer.Option(None, min=1, help="Threads (OpenCV setNumThreads / ORT intra-op); "
                                                         "default: usable CPUs."),
    backend: str = typer.Option("ort", help="opencv (OpenCV DNN, darknet files) or ort (ONNX Runtime)."),
    cfg: Path | None = typer.Option(None, help="A darknet cfg instead of the shipped one."),
    weights: Path | None = typer.Option(None, help="Darknet weights for --cfg (default: seeded, generated)."),
    onnx: Path | None = typer.Option(None, help="An ONNX model for --backend ort (default: exported)."),
    classes: int = typer.Option(1, help="1 or 80: which shipped cfg."),
    seed: int = typer.Option(0, min=0, help="Seed of the generated (untrained) weights."),
    graph_opt: str = typer.Option("all", help="ORT graph optimisation: disable, basic, extended, all."),
    spin: bool = typer.Option(False, help="ORT worker threads spin while idle."),
    winograd: bool = typer.Option(True, help="OpenCV DNN Winograd convolutions."),
    conf: float = typer.Option(0.25, help="Detection confidence threshold."),
    sample: Path | None = typer.Option(None, help="Recorded frames (default: the shipped "
                                                  "datasets/sim_sample.npz; ldvrl-bench dataset record)."),
    frames: int | None = typer.Option(None, min=1, help="Use only the first N frames of the sample."),
    warmup: int = typer.Option(10, min=1, help="Untimed calls first (the first call is never timed)."),
    min_runs: int = typer.Option(30, min=1, help="Timed calls at least."),
    min_time: float = typer.Option(2.0, min=0.0, help="Timed seconds at least."),
    max_runs: int = typer.Option(5000, min=1, help="Timed calls at most."),
    as_json: bool = typer.Option(False, "--json", help="Print the result object (with every sample) as JSON."),
    compare: bool = typer.Option(False, "--compare", help="Run Figs. 13 and 14, the size sweep and the "
                                                          "backend table; write tables and charts to --out."),
    out: Path | None = typer.Option(None, help="--compare: output folder (required). Otherwise: also write "
                                               "the JSON result to this file."),
    parity: bool = typer.Option(False, "--parity", help="Instead of timing: compare OpenCV and ORT boxes and raw "
                                                        "outputs on every sample frame (same weights)."),
    parity_conf: float = typer.Option(0.1, help="--parity: confidence threshold (low, so that untrained weights "
                                                "give many boxes per frame to compare)."),
    fig13_input: str = typer.Option("rgb", help="--compare: YOLO input kind in Fig. 13."),
    sizes: str = typer.Option("128x96,256x160,416x416", help="--compare: input sizes of the sweep."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file (--compare: write into a "
                                                      "folder that already holds files)."),
) -> None:
    """Time a detector one frame at a time on recorded simulator frames; p50/p90/p99/mean and throughput.

    Warm-up calls are discarded, the thread count is fixed and reported, and every timed call is kept in
    the JSON output. Weights are seeded and untrained (latency does not depend on their values).
    """
    from ldvrl_bench.bench.detect import DetectConfig, Timing, detect_record, parity_report, run_compare, run_detect
    from ldvrl_bench.bench.frames_sample import default_sample
    from ldvrl_runtime.cli_errors import UsageError
    from ldvrl_runtime.detectors.yolo_layout import parse_size
    from ldvrl_runtime.fileio import check_new_file, check_new_folder, write_json_atomic
    from ldvrl_runtime.provenance import result_record, usable_cpus

    sample = sample or default_sample()
    if out is not None and not compare:
        check_new_file(out, force=force)
    if out is not None and compare:
        check_new_folder(out, force=force)
    try:
        timing = Timing(warmup=warmup, min_runs=min_runs, min_time_s=min_time, max_runs=max(max_runs, min_runs))
        n_threads = threads or usable_cpus()
        if compare:
            if out is None:
                raise ValueError("--compare needs --out DIR")
            sweep = [parse_size(s.strip()) for s in sizes.split(",") if s.strip()]
            command = "ldvrl-bench " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else None
            record = run_compare(out, threads=n_threads, timing=timing, fig13_input=fig13_input, classes=classes,
                                 seed=seed, sizes=sweep, sample=str(sample), command=command,
                                 progress=lambda s: typer.echo(f"  {s}", err=True))
            typer.echo((out / "summary.md").read_text(encoding="utf-8"))
            typer.echo(f"wrote {out}/: summary.md, compare.json, samples.csv, <figure>.csv/.md/.png", err=True)
            if as_json:
                typer.echo(json.dumps(record["results"]["ratios"], indent=2))
            return
        config = DetectConfig(method=method, input_kind=input_kind, size=parse_size(size), backend=backend,
                              threads=n_threads, classes=classes, seed=seed, cfg=str(cfg) if cfg else None,
                              weights=str(weights) if weights else None, onnx=str(onnx) if onnx else None,
                              graph_optimization_level=graph_opt, allow_spinning=spin, winograd=winograd,
                              conf_threshold=conf, sample=str(sample), frames=frames)
        if parity:
            rep = parity_report(config, conf_threshold=parity_conf)
            rec = result_record("detect-parity", rep, config=config.to_dict(), seed=seed)
            if out is not None:
                write_json_atomic(out, rec)
            typer.echo(json.dumps(rec if as_json else rep, indent=2, default=str))
            return
        row = run_detect(config, timing)
    except FileNotFoundError as exc:  # a file the user named (or the shipped sample) is missing: usage, exit 2
        raise UsageError(str(exc)) from None
    record = detect_record(config, row)
    if out is not None:
        write_json_atomic(out, record)
    if as_json:
        typer.echo(json.dumps(record, default=str))
        return
    typer.echo(f"{row['label']}: n={row['n']} p50={row['p50_ms']:.4f} ms p90={row['p90_ms']:.4f} ms "
               f"p99={row['p99_ms']:.4f} ms mean={row['mean_ms']:.4f} ms, {row['throughput_per_s']:.1f} frames/s "
               f"(detected in {row['detected_frames']}/{row['frames']} frames; {record['cpu_model']})")
