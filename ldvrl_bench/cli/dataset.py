"""`ldvrl-bench dataset ...`: record and inspect the simulator frame sample the benchmarks use."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import typer

from ldvrl_runtime.cli_errors import UsageError

dataset_app = typer.Typer(no_args_is_help=True, help="Recorded simulator frames (depth, RGB, seg, box).")


@dataset_app.command("record")
def record(
    out: Path = typer.Option(Path("datasets/sim_sample.npz"), help="Destination .npz."),
    frames: int = typer.Option(96, min=1, help="Frames to record (one per simulator step)."),
    seed: int = typer.Option(0, min=0, help="env.reset seed of the first episode (then seed+1...)."),
    policy: str = typer.Option("servo", help="servo (keeps the target in view) or random."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file."),
) -> None:
    """Fly the simulator with a reference policy and record the newest frame of each observation."""
    from ldvrl_bench.bench.frames_sample import load_sample, record_sample
    from ldvrl_runtime.fileio import check_new_file

    check_new_file(out, force=force)
    path = record_sample(out, frames=frames, seed=seed, policy=policy)
    s = load_sample(path)
    typer.echo(f"wrote {path} ({path.stat().st_size} bytes): {len(s)} frames, target visible in "
               f"{int(s.visible.sum())}, {s.meta.get('episodes')} episode(s)")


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
) -> None:
    """Record full 5-frame observations, boxes, actions (and a DQN's Q-values) for `ldvrl-run --source FILE`."""
    from ldvrl_bench.data.episodes import record_episodes

    res = record_episodes(model, out, episodes=n_episodes, seed=seed, rgb=rgb, force=force, progress=progress)
    outcomes = ", ".join(f"{e['env_seed']}:{e['outcome']}" for e in res["episodes"])
    typer.echo(f"wrote {res['path']} ({res['bytes']} bytes): {res['decisions']} decisions in "
               f"{len(res['episodes'])} episode(s) [{outcomes}]")
