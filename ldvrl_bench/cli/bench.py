"""`ldvrl-bench bench ...`: throughput and memory benchmarks."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from ldvrl_bench.cli.bench_deploy import pipeline_cmd, quantize_cmd
from ldvrl_bench.cli.detect import detect
from ldvrl_bench.cli.options import threads_option, use_threads
from ldvrl_runtime.fileio import check_new_file
from ldvrl_runtime.provenance import result_record, write_json_atomic

bench_app = typer.Typer(no_args_is_help=True, help="Throughput and memory benchmarks.")
bench_app.command("detect")(detect)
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
    threads: int = threads_option(),
) -> None:
    """Env steps/s and frames/s, and the bare renderer's frames/s on the same scene and poses."""
    threads = use_threads(threads)
    from ldvrl_bench.bench.env_bench import bench_env
    from ldvrl_bench.sim import EnvConfig

    if out is not None:
        check_new_file(out, force=force)
    cfg = EnvConfig()
    res = bench_env(steps=steps, seed=seed, config=cfg, obs_mode=obs_mode)
    if _emit("bench-env", res, {"env": cfg.to_dict(), "obs_mode": obs_mode, "threads": threads}, seed, out, as_json):
        return
    t = Table(title=f"env throughput ({res['steps']} steps, obs_mode={obs_mode})")
    for col in ("steps/s", "frames/s", "renderer frames/s", "env/renderer", "env RSS MB"):
        t.add_column(col, justify="right")
    t.add_row(f"{res['steps_per_s']:.1f}", f"{res['frames_per_s']:.1f}", f"{res['renderer_frames_per_s']:.1f}",
              f"{res['env_to_renderer_ratio']:.2f}", f"{res['rss_delta_bytes'] / 2**20:.0f}")
    Console().print(t)


@bench_app.command("mavlink")
def mavlink_cmd(
    model: Path | None = typer.Option(None, "--model", help="Exported policy (.onnx; default: the shipped "
                                                           "weights/dqn.onnx)."),
    episodes: int = typer.Option(20, min=1, help="Episodes of each loop (evaluation env seeds, as evaluate)."),
    seeds: str = typer.Option("0", help="Evaluation seeds, e.g. 0,1,2 or 0-2."),
    mavlink_rate: float = typer.Option(20.0, help="Set-points per second on the wire (2 < rate <= 50)."),
    threads: int = typer.Option(1, min=1, help="ONNX Runtime intra-op threads."),
    stepping: str = typer.Option("lockstep", help="lockstep (the world steps when the answer arrives: fast, "
                                 "exact) or realtime (a step every 0.5 s of wall time, the latency a vehicle sees)."),
    out: Path | None = typer.Option(None, "--out", help="Write mavlink.json (result record) and mavlink.md here."),
    as_json: bool = typer.Option(False, "--json", help="Print the results as JSON."),
    force: bool = typer.Option(False, "--force", help="Write into an --out folder that already holds files."),
) -> None:
    """The closed loop over MAVLink (UDP, the sim as the vehicle) vs in-process on the same env seeds: success
    of each, whether every action matched, and the frame -> set-point latency the link adds."""
    threads = use_threads(threads)
    import sys

    from ldvrl_bench.bench.mavlink import markdown, run_mavlink_bench, write_outputs
    from ldvrl_runtime.fileio import check_new_folder
    from ldvrl_runtime.io.mavlink_wire import MavlinkOptions
    from ldvrl_runtime.paths import shipped_file
    from ldvrl_runtime.seeds import eval_env_seeds, parse_seeds

    MavlinkOptions("udpout:127.0.0.1:14540", rate_hz=mavlink_rate)  # a bad rate: one line, before any work
    from ldvrl_bench.sim.mavlink_source import STEPPING

    if stepping not in STEPPING:
        raise ValueError(f"--stepping must be one of {', '.join(STEPPING)}, got {stepping!r}")
    seed_list = parse_seeds(seeds)
    model = model if model is not None else shipped_file("dqn.onnx")
    if not model.is_file():
        raise ValueError(f"--model {model} does not exist")
    if out is not None:
        check_new_folder(out, force=force)
    say = None if as_json else (lambda line: typer.echo(line, err=True))
    res = run_mavlink_bench(model, env_seeds=eval_env_seeds(seed_list, episodes), rate_hz=mavlink_rate,
                            threads=threads, stepping=stepping, progress=say)
    command = "ldvrl-bench bench mavlink " + " ".join(sys.argv[3:]) if len(sys.argv) > 3 else \
        "ldvrl-bench bench mavlink"
    record = result_record("bench-mavlink", res, config={"model": str(model), "episodes": episodes,
                                                         "seeds": seed_list, "rate_hz": mavlink_rate,
                                                         "threads": threads, "stepping": stepping,
                                                         "command": command}, seed=seed_list[0])
    if out is not None:
        write_outputs(out, record)
    if as_json:
        typer.echo(json.dumps(res, indent=2, default=str))
        return
    typer.echo(markdown(record))
    if out is not None:
        typer.echo(f"wrote {out}/mavlink.{{json,md}}")


@bench_app.command("replay")
def replay_cmd(
    capacity: int = typer.Option(10_000, min=1, help="Transitions to fill the buffer with (paper 10,000)."),
    input_kind: str = typer.Option("depth", "--input", help="Stored frames: depth (uint8 codes) or rgb."),
    seed: int = typer.Option(0, help="Seed of the random observations, actions and sampling."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    out: Path | None = typer.Option(None, help="Also write the result record to this JSON file."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file."),
    threads: int = threads_option(),
) -> None:
    """Replay-buffer memory (bytes held, RSS growth) and sample throughput for a full buffer."""
    threads = use_threads(threads)
    from ldvrl_bench.bench.update import bench_replay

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


@bench_app.command("update")
def update_cmd(
    what: str = typer.Option("updates", help="updates (env step vs action vs sampling vs gradient update, per "
                                             "update variant), options (the tuned DQN's update with each "
                                             "option: n-step, dueling, ...) or checkpoint (size, write time, "
                                             "resume memory)."),
    compile_nets: bool = typer.Option(False, "--compile", help="updates: also time torch.compile (slow to compile)."),
    ddpg: bool = typer.Option(False, "--ddpg", help="updates: also time the DDPG update."),
    min_time: float = typer.Option(3.0, min=0.1, max=600.0, help="updates: seconds of timed updates per variant."),
    threads: int = typer.Option(1, min=1, max=256, help="options: torch threads."),
    calls: int = typer.Option(120, min=5, max=100_000, help="options: timed calls per variant."),
    out: Path | None = typer.Option(None, help="Write the result record to this JSON file (a new file, or --force)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file."),
) -> None:
    """Where a training step's time goes: env step, action selection, replay sampling, gradient update."""
    from ldvrl_bench.bench import update

    kinds = ("updates", "options", "checkpoint")
    if what not in kinds:
        raise ValueError(f"--what {what!r} is not one of {', '.join(kinds)}")
    if out is not None:
        check_new_file(out, force=force)
    if what == "checkpoint":
        res = update.bench_checkpoint()
    elif what == "options":
        res = update.time_dqn_options(threads=threads, calls=calls)
    else:
        res = update.run(compile_nets=compile_nets, ddpg=ddpg, min_time_s=min_time)
    config = {"what": what, "compile": compile_nets, "ddpg": ddpg, "min_time": min_time, "threads": threads,
              "calls": calls}
    if not _emit("agents-speed", res, config, 0, out, out is None):
        typer.echo(f"wrote {out}")
