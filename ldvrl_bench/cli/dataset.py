"""`ldvrl-bench dataset ...`: record and inspect the simulator frame sample the benchmarks use."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import typer

from ldvrl_bench.cli.options import plural, threads_option, use_threads
from ldvrl_runtime.cli_errors import UsageError

dataset_app = typer.Typer(no_args_is_help=True, help="Recorded simulator frames (depth, RGB, seg, box).")


@dataset_app.command("record")
def record(
    out: Path = typer.Option(Path("datasets/sim_sample.npz"), help="Destination .npz."),
    frames: int = typer.Option(96, min=1, help="Frames to record (one per simulator step)."),
    seed: int = typer.Option(0, min=0, help="env.reset seed of the first episode (then seed+1...)."),
    policy: str = typer.Option("servo", help="servo (keeps the target in view) or random."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file."),
    threads: int = threads_option(),
) -> None:
    """Fly the simulator with a reference policy and record the newest frame of each observation."""
    threads = use_threads(threads)
    from ldvrl_bench.bench.frames_sample import load_sample, record_sample
    from ldvrl_runtime.fileio import check_new_file

    check_new_file(out, force=force)
    path = record_sample(out, frames=frames, seed=seed, policy=policy)
    s = load_sample(path)
    typer.echo(f"wrote {path} ({path.stat().st_size} bytes): {len(s)} frames, target visible in "
               f"{int(s.visible.sum())}, {plural(int(s.meta.get('episodes') or 0), 'episode')}")


@dataset_app.command("info")
def info(
    path: Path | None = typer.Argument(None, help="A recorded sample (default: the shipped datasets/sim_sample.npz)."),
) -> None:
    """Print a recorded sample's shapes, visibility and metadata."""
    from ldvrl_bench.bench.frames_sample import default_sample, load_sample

    path = path or default_sample()
    try:
        s = load_sample(path)
    except FileNotFoundError as exc:  # the file the user named: a usage error (exit 2)
        raise UsageError(str(exc)) from None
    vis = s.boxes[s.visible]
    summary = {"file": str(path), "frames": len(s), "shape": list(s.seg.shape[1:]),
               "visible_frames": int(s.visible.sum()), "target_ids": np.unique(s.target_ids).tolist(),
               "mean_box_height_px": float(np.mean(vis[:, 3] - vis[:, 1])) if len(vis) else None, "meta": s.meta}
    typer.echo(json.dumps(summary, indent=2, default=str))


@dataset_app.command("episodes")
def episodes(
    model: str = typer.Option(..., help="The recorder: a DQN .pt file (weights/dqn-depth-stack.pt) or 'servo'."),
    out: Path = typer.Option(..., help="Destination .npz (the runtime's recording format)."),
    n_episodes: int = typer.Option(2, "--episodes", min=1, help="Episodes to record."),
    seed: int = typer.Option(0, min=0, help="Evaluation seed: episode i uses evaluate's env seed for (seed, i)."),
    rgb: bool = typer.Option(False, "--rgb", help="Also store the RGB frames (about 3x the size)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    threads: int = threads_option(),
) -> None:
    """Record full 5-frame observations, boxes, actions (and a DQN's Q-values) for `ldvrl-run --source FILE`."""
    threads = use_threads(threads)
    from ldvrl_bench.data.episodes import record_episodes

    res = record_episodes(model, out, episodes=n_episodes, seed=seed, rgb=rgb, force=force, progress=progress)
    outcomes = ", ".join(f"{e['env_seed']}:{e['outcome']}" for e in res["episodes"])
    typer.echo(f"wrote {res['path']} ({res['bytes']} bytes): {res['decisions']} decisions in "
               f"{plural(len(res['episodes']), 'episode')} [{outcomes}]")


@dataset_app.command("detect")
def detect(
    n: int = typer.Option(6000, "--n", min=3, help="Frames in all (every split and source)."),
    seed: int = typer.Option(0, min=0, help="The one seed: world seeds, poses and episode seeds come from it."),
    out: Path = typer.Option(..., help="Dataset folder (missing or empty; never overwritten), e.g. "
                             "<cache>/datasets/detect-v1."),
    input_kind: str = typer.Option("both", "--input", help="Image kinds to write: rgb, depth or both."),
    worlds: int | None = typer.Option(None, min=3, help="Worlds (obstacle layouts; split 70/15/15 by world). "
                                      "Default: n // 100 within [3, 60]."),
    stride: int = typer.Option(2, min=1, help="Flights keep the newest frame of every k-th decision."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    threads: int = threads_option("Intra-op threads of torch and ONNX Runtime (default 1); the DQN flying the "
                                  "dataset's episodes runs on 1 whatever this says, so its bytes never depend on it."),
) -> None:
    """Render a YOLO + COCO detection dataset of the target: random poses and servo / DQN flights, labelled
    from the segmentation mask (the env's box), split train/val/test by world (datasets/README.md)."""
    threads = use_threads(threads)
    from ldvrl_bench.data.detect import DetectDatasetConfig, build_detect_dataset
    from ldvrl_runtime.frames import INPUT_KINDS

    choices = (*INPUT_KINDS, "both")
    if input_kind not in choices:
        raise UsageError(f"--input must be one of {', '.join(choices)}, got {input_kind!r}")
    inputs = INPUT_KINDS if input_kind == "both" else (input_kind,)
    cfg = DetectDatasetConfig(n=n, seed=seed, inputs=inputs, worlds=worlds, flight_stride=stride)
    m = build_detect_dataset(cfg, out, progress=progress)
    split = ", ".join(f"{s} {m['n_images'][s]}" for s in m["n_images"])
    typer.echo(f"wrote {out}: {sum(m['n_images'].values())} images ({split}), sources {m['sources']}, "
               f"content sha256 {m['content_sha256']}")


@dataset_app.command("bag")
def bag(
    out: Path = typer.Option(..., help="The bag: a .mcap (or .db3) file, or a bag folder (never overwritten)."),
    model: Path = typer.Option(Path("weights/dqn.onnx"), help="The exported .onnx policy that flies (as ldvrl-run)."),
    n_episodes: int = typer.Option(2, "--episodes", min=1, help="Episodes to fly and write."),
    seed: int = typer.Option(0, min=0, help="Evaluation seed: episode i uses evaluate's env seed for (seed, i)."),
    depth_encoding: str = typer.Option("32FC1", help="Depth image encoding: 32FC1 (metres, exact) or 16UC1 (mm)."),
    rgb: bool = typer.Option(True, "--rgb/--no-rgb", help="Also write the colour frames."),
    storage: str = typer.Option("mcap", help="Storage of a bag folder: mcap or sqlite3 (a file's suffix decides)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out."),
    threads: int = threads_option(),
) -> None:
    """Fly the simulator with ldvrl-run's tracker and write its frames and actions as a ROS 2 bag; replay it
    with `ldvrl-run --model MODEL --source OUT` (agreement with the recorded actions)."""
    threads = use_threads(threads)
    from ldvrl_bench.data.bag import record_bag

    res = record_bag(model, out, episodes=n_episodes, seed=seed, depth_encoding=depth_encoding, rgb=rgb,
                     storage=storage, force=force)
    outcomes = ", ".join(f"{e['env_seed']}:{e['outcome']}" for e in res["episodes"])
    typer.echo(f"wrote {res['path']} ({res['bytes']} bytes, {res['depth_encoding']} depth): {res['decisions']} "
               f"decisions in {plural(len(res['episodes']), 'episode')} [{outcomes}]; replay: ldvrl-run --model "
               f"{res['model']} --source {res['path']}")


@dataset_app.command("mcap-info")
def mcap_info(
    path: Path = typer.Argument(..., help="An .mcap file: a flight recording (ldvrl-run --record) or a bag."),
    out: Path | None = typer.Option(None, help="Also write the summary as a JSON result file here (new file)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out."),
) -> None:
    """Channels (topic, schema, message count), time span, episodes and metadata of an MCAP file."""
    from ldvrl_runtime.fileio import check_new_file, write_json_atomic
    from ldvrl_runtime.io.flight_mcap import mcap_summary
    from ldvrl_runtime.paths import portable_path
    from ldvrl_runtime.provenance import result_record

    if out is not None:
        check_new_file(out, force=force)
    info = mcap_summary(path)
    if out is not None:
        command = f"ldvrl-bench dataset mcap-info {portable_path(path)} --out {portable_path(out)}"
        write_json_atomic(out, {**result_record("dataset mcap-info", info, config={"file": portable_path(path)}),
                                "command": command})
    width = max(len(c["topic"]) for c in info["channels"]) if info["channels"] else 5
    typer.echo(f"{info['file']}: {info['bytes']} bytes, {info['messages']} messages over {info['duration_s']:g} s")
    for c in info["channels"]:
        typer.echo(f"  {c['topic']:<{width}}  {c['schema'] or '-':<26} {c['message_encoding']:<5} {c['messages']:>7}")
    for e in info["episodes"]:
        typer.echo(f"  episode {e['episode']} (env seed {e['env_seed']}): {e['outcome']}, {e['length']} steps")
    ended = info["metadata"].get("ldvrl", {}).get("ended")
    if ended:
        typer.echo(f"  recording ended: {ended}")
