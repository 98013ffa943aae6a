"""`ldvrl-bench sim serve`: the tracking world as a standalone MAVLink vehicle with a ZeroMQ camera."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import typer

sim_app = typer.Typer(no_args_is_help=True, help="The simulator as a vehicle other programs fly.")


@sim_app.command("serve")
def serve_cmd(
    mavlink: str = typer.Option("udpout:127.0.0.1:14540", help="The vehicle's MAVLink link (PX4 SITL's offboard "
                                "port: it sends to 14540, where MAVSDK or `ldvrl-run --mavlink "
                                "udpin:127.0.0.1:14540` listen)."),
    camera: str = typer.Option("tcp://127.0.0.1:5570", help="ZeroMQ PUB address of the camera stream "
                               "(`ldvrl-run --source zmq:tcp://127.0.0.1:5570`)."),
    control: str = typer.Option("tcp://127.0.0.1:5571", help="ZeroMQ REP address of episode control "
                                "(status, reset, stop)."),
    episodes: int = typer.Option(20, min=1, help="Episodes to run (evaluation env seeds, as evaluate)."),
    seeds: str = typer.Option("0", help="Evaluation seeds, e.g. 0 or 0-2 (as evaluate)."),
    env_set: list[str] = typer.Option([], "--env-set", help="Env config field KEY=VALUE (repeatable)."),
    model: Path | None = typer.Option(None, help="Take the camera's frame layout and the action speeds from this "
                                      "exported policy (.onnx) [default: the env config's]."),
    offboard_wait: float = typer.Option(60.0, min=0.0, help="Seconds to wait for OFFBOARD before the first "
                                        "episode (a companion taking control starts it)."),
    start_in_offboard: bool = typer.Option(False, "--start-in-offboard", help="Start in OFFBOARD (no mode "
                                           "change needed; the offboard-loss rule still applies)."),
    out: Path | None = typer.Option(None, help="Write the result record (episodes, latency, the vehicle's "
                                    "counts) to this .json file."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    record: Path | None = typer.Option(None, help="Also record the flight for Foxglove as a new .mcap file: frames, "
                                       "the true box, the set-points flown, poses (extra [foxglove])."),
) -> None:
    """Run the world on the wall clock as a PX4-flavoured vehicle (docs/flight.md, "sim serve")."""
    import contextlib

    from ldvrl_bench.runs.config import apply_env_overrides, parse_assignments
    from ldvrl_bench.sim.config import EnvConfig
    from ldvrl_bench.sim.mavlink_vehicle import VehicleConfig
    from ldvrl_bench.sim.serve import ControlServer, ServedSim, serve
    from ldvrl_runtime.fileio import write_json_atomic
    from ldvrl_runtime.io import mavlink_wire as wire
    from ldvrl_runtime.io.flight_mcap import FlightRecorder, check_record_path, require_mcap
    from ldvrl_runtime.io.zmq_camera import CameraPublisher, check_endpoint
    from ldvrl_runtime.paths import shipped_or_given
    from ldvrl_runtime.policy import OnnxPolicy
    from ldvrl_runtime.provenance import result_record
    from ldvrl_runtime.seeds import eval_env_seeds, parse_seeds

    wire.check_connection(mavlink, listen_on_any_port=True)
    check_endpoint(camera, what="--camera")
    check_endpoint(control, what="--control")
    if camera == control:
        raise ValueError(f"--camera and --control are both {camera!r}: give two addresses")
    if out is not None and out.exists():
        raise ValueError(f"{out} exists: choose another --out (result files are never overwritten)")
    if record is not None:
        check_record_path(record)
        require_mcap()
        if out is not None and out.resolve() == record.resolve():
            raise ValueError(f"--out {out} and --record {record} are the same path: name two different ones")
    seed_list = parse_seeds(seeds)
    env_kwargs = apply_env_overrides("uav", {}, parse_assignments(env_set, "--env-set"))
    if model is not None:
        policy = OnnxPolicy(shipped_or_given(model, "weights"))
        spec, speeds = policy.spec, policy.speeds
    else:
        cfg = EnvConfig.from_dict(dict(env_kwargs))
        spec, speeds = cfg.frame_spec, cfg.speeds
    served = ServedSim(eval_env_seeds(seed_list, episodes), spec, speeds, env_kwargs, mavlink=mavlink,
                       vehicle=VehicleConfig(start_in_offboard=start_in_offboard), offboard_wait_s=offboard_wait)
    publisher = controller = None
    t0 = time.monotonic()
    records: list[dict] = []
    recorder = None if record is None else FlightRecorder(record, poses=served.poses, info={
        "command": "sim serve", "mavlink": mavlink, "camera": camera, "seeds": seeds})
    try:
        publisher = CameraPublisher(camera)
        controller = ControlServer(served, control)
        print(f"sim serve: MAVLink {mavlink}, camera {camera}, control {control}; {episodes} episode(s), waiting "
              f"up to {offboard_wait:g} s for OFFBOARD", file=sys.stderr, flush=True)
        with recorder if recorder is not None else contextlib.nullcontext():
            records = serve(served, publisher, recorder=recorder, on_episode=lambda r: print(
                f"sim serve: episode {r['episode']} (env seed {r['env_seed']}): {r['outcome']}, {r['length']} steps",
                file=sys.stderr, flush=True))
    finally:
        wall_s = time.monotonic() - t0
        described = served.describe()
        if controller is not None:
            controller.close()
        if publisher is not None:
            camera_desc = publisher.describe()
            publisher.close()
        else:
            camera_desc = None
        served.close()
    succ = [bool(r["success"]) for r in records]
    summary = {"episodes": len(records), "success_rate": (sum(succ) / len(succ)) if succ else None,
               "outcomes": {o: sum(r["outcome"] == o for r in records)
                            for o in sorted({str(r["outcome"]) for r in records})},
               "frame_to_setpoint_ms": described["frame_to_setpoint_ms"], "wall_s": round(wall_s, 3)}
    if recorder is not None:
        summary["recording"] = recorder.describe()
    results = {**summary, "per_episode": records, "source": described, "camera": camera_desc}
    config = {"mavlink": mavlink, "camera": camera, "control": control, "episodes": episodes, "seeds": seed_list,
              "env_set": list(env_set), "model": str(model) if model else None, "offboard_wait_s": offboard_wait,
              "start_in_offboard": start_in_offboard, "record": str(record) if record is not None else None}
    if out is not None:
        write_json_atomic(out, result_record("sim serve", results, config=config, seed=seed_list[0]))
    if as_json:
        typer.echo(json.dumps({**summary, "config": config}, indent=2))
    else:
        typer.echo(f"sim serve: {summary['episodes']} episode(s), success rate {summary['success_rate']}, "
                   f"outcomes {summary['outcomes']}, frame -> set-point {summary['frame_to_setpoint_ms']}")
        if recorder is not None:
            typer.echo(f"sim serve: recorded {record} ({sum(recorder.counts.values())} messages on "
                       f"{len(recorder.counts)} channels)")


@sim_app.command("compare")
def compare_cmd(
    model: Path = typer.Option(Path("weights/dqn.onnx"), help="Exported policy (.onnx) both loops fly."),
    episodes: int = typer.Option(20, min=1, help="Episodes (evaluation env seeds, as evaluate)."),
    seeds: str = typer.Option("0", help="Evaluation seeds, e.g. 0 or 0-2."),
    out: Path = typer.Option(..., help="Folder for two-process.json (the result record), serve.json, run.json."),
) -> None:
    """`sim serve` + `ldvrl-run` in two processes vs the in-process loop, same seeds (docs/flight.md)."""
    from ldvrl_bench.bench.two_process import run_two_process
    from ldvrl_runtime.fileio import write_json_atomic
    from ldvrl_runtime.paths import shipped_or_given
    from ldvrl_runtime.provenance import result_record
    from ldvrl_runtime.seeds import parse_seeds

    target = out / "two-process.json"
    if target.exists():
        raise ValueError(f"{target} exists: choose another --out (result files are never overwritten)")
    seed_list = parse_seeds(seeds)
    rec = run_two_process(shipped_or_given(model, "weights"), seeds=seed_list, episodes=episodes, work_dir=out,
                          progress=lambda line: print(f"sim compare: {line}", file=sys.stderr, flush=True))
    command = f"ldvrl-bench sim compare --model {model} --episodes {episodes} --seeds {seeds} --out {out}"
    write_json_atomic(target, {**result_record("sim compare", rec, config={"model": str(model), "episodes": episodes,
                                                                           "seeds": seed_list}, seed=seed_list[0]),
                               "command": command})
    a, b = rec["in_process"], rec["two_process"]
    lat = b["frame_to_setpoint_ms"] or {}
    typer.echo(f"in-process success {a['success_rate']:.3f}; two processes {b['success_rate']:.3f} "
               f"({rec['same_outcome_episodes']}/{episodes} same outcome); frame -> set-point p50 "
               f"{lat.get('p50_ms')} ms, p99 {lat.get('p99_ms')} ms")
