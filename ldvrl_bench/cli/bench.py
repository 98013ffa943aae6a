"""`ldvrl-bench bench ...`: throughput and memory benchmarks."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from ldvrl_runtime.provenance import result_record, write_json_atomic
from rich.console import Console
from rich.table import Table

bench_app = typer.Typer(no_args_is_help=True, help="Throughput and memory benchmarks.")


@bench_app.command("env")
def env_cmd(
    steps: int = typer.Option(300, min=1, help="Env steps to time."),
    seed: int = typer.Option(0, help="Seed of the env and the random action stream."),
    obs_mode: str = typer.Option("depth", help="Observation mode: depth, rgb, depth+rgb, full."),
    as_json: bool = typer.Option(False, "--json", help="Print the result record as JSON."),
    out: Path | None = typer.Option(None, help="Also write the result record to this JSON file."),
) -> None:
    """Env steps/s and frames/s, and the bare renderer's frames/s on the same scene and poses."""
    from ldvrl_bench.bench.env_bench import bench_env
    from ldvrl_bench.sim import EnvConfig

    cfg = EnvConfig()
    try:
        res = bench_env(steps=steps, seed=seed, config=cfg, obs_mode=obs_mode)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    record = result_record("bench-env", res, config={"env": cfg.to_dict(), "obs_mode": obs_mode}, seed=seed)
    flat = {**res, "machine": record["machine"], "versions": record["versions"], "seed": seed}
    if out is not None:
        write_json_atomic(out, record)
    if as_json:
        typer.echo(json.dumps(flat, indent=2))
        return
    t = Table(title=f"env throughput ({res['steps']} steps, obs_mode={obs_mode})")
    for col in ("steps/s", "frames/s", "renderer frames/s", "env/renderer", "env RSS MB"):
        t.add_column(col, justify="right")
    t.add_row(f"{res['steps_per_s']:.1f}", f"{res['frames_per_s']:.1f}", f"{res['renderer_frames_per_s']:.1f}",
              f"{res['env_to_renderer_ratio']:.2f}", f"{res['rss_delta_bytes'] / 2**20:.0f}")
    Console().print(t)
