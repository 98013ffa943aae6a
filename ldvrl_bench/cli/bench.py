"""`ldvrl-bench bench ...`: throughput and memory benchmarks."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from ldvrl_bench.cli.bench_deploy import pipeline_cmd, quantize_cmd
from ldvrl_runtime.fileio import check_new_file
from ldvrl_runtime.provenance import result_record, write_json_atomic

bench_app = typer.Typer(no_args_is_help=True, help="Throughput and memory benchmarks.")
bench_app.command("pipeline")(pipeline_cmd)
bench_app.command("quantize")(quantize_cmd)


def _emit(kind: str, res: dict[str, Any], config: dict[str, Any], seed: int, out: Path | None,
          as_json: bool) -> bool:
    """Write the result record to ``out`` (if given); print the flat JSON if asked. True when printed."""
    record = result_record(kind, res, config=config, seed=seed)
    if out is not None:
        write_json_atomic(out, record)
    if as_json:
        flat = {**res, "machine": record["machine"], "versions": record["versions"], "seed": seed}
        typer.echo(json.dumps(flat, indent=2))
    return as_json


@bench_app.command("env")
def env_cmd(
    steps: int = typer.Option(300, min=1, help="Env steps to time."),
    seed: int = typer.Option(0, help="Seed of the env and the random action stream."),
    obs_mode: str = typer.Option("depth", help="Observation mode: depth, rgb, depth+rgb, full."),
    as_json: bool = typer.Option(False, "--json", help="Print the result record as JSON."),
    out: Path | None = typer.Option(None, help="Also write the result record to this JSON file."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file."),
) -> None:
    """Env steps/s and frames/s, and the bare renderer's frames/s on the same scene and poses."""
    from ldvrl_bench.bench.env_bench import bench_env
    from ldvrl_bench.sim import EnvConfig

    if out is not None:
        check_new_file(out, force=force)
    cfg = EnvConfig()
    res = bench_env(steps=steps, seed=seed, config=cfg, obs_mode=obs_mode)
    if _emit("bench-env", res, {"env": cfg.to_dict(), "obs_mode": obs_mode}, seed, out, as_json):
        return
    t = Table(title=f"env throughput ({res['steps']} steps, obs_mode={obs_mode})")
    for col in ("steps/s", "frames/s", "renderer frames/s", "env/renderer", "env RSS MB"):
        t.add_column(col, justify="right")
    t.add_row(f"{res['steps_per_s']:.1f}", f"{res['frames_per_s']:.1f}", f"{res['renderer_frames_per_s']:.1f}",
              f"{res['env_to_renderer_ratio']:.2f}", f"{res['rss_delta_bytes'] / 2**20:.0f}")
    Console().print(t)


@bench_app.command("replay")
def replay_cmd(
    capacity: int = typer.Option(10_000, min=1, help="Transitions to fill the buffer with (paper 10,000)."),
    input_kind: str = typer.Option("depth", "--input", help="Stored frames: depth (uint8 codes) or rgb."),
    seed: int = typer.Option(0, help="Seed of the random observations, actions and sampling."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    out: Path | None = typer.Option(None, help="Also write the result record to this JSON file."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file."),
) -> None:
    """Replay-buffer memory (bytes held, RSS growth) and sample throughput for a full buffer."""
    from ldvrl_bench.agents.speed import bench_replay

    if out is not None:
        check_new_file(out, force=force)
    res = bench_replay(capacity=capacity, input_kind=input_kind, seed=seed)
    if _emit("bench-replay", res, {"capacity": capacity, "input_kind": input_kind}, seed, out, as_json):
        return
    t = Table(title=f"replay buffer ({res['transitions']:,} transitions, {input_kind})")
    for col in ("MB held", "RSS delta MB", "naive fp32 MB", "sample p50 ms", "transitions/s sampled"):
        t.add_column(col, justify="right")
    t.add_row(f"{res['bytes'] / 1e6:.0f}", f"{res['rss_delta_bytes'] / 1e6:.0f}",
              f"{res['naive_float32_bytes'] / 1e6:.0f}", f"{res['sample_p50_ms']:.2f}",
              f"{res['sample_transitions_per_s']:,.0f}")
    Console().print(t)
