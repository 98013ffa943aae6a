"""`ldvrl-run`: fly an exported DQN (``.onnx``) with nothing but numpy, OpenCV and ONNX Runtime.

``ldvrl-run --model weights/dqn.onnx`` flies the embedded simulator closed-loop (the toolkit's
source, found through the ``ldvrl_runtime.sources`` entry point) on the held-out evaluation seeds of
``ldvrl-bench evaluate``; ``--source FILE`` replays a recording made by ``ldvrl-bench dataset
episodes`` and reports how often the runtime took the recorded action.
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

import ldvrl_runtime
from ldvrl_runtime.actions import SPEED_CEILING, ActionSpeeds, SpeedEnvelope
from ldvrl_runtime.cli_errors import OneLineErrorsCommand
from ldvrl_runtime.configs import check_threads
from ldvrl_runtime.detectors.registry import DetectorOptions, detector_maker, get_detector, model_summary
from ldvrl_runtime.errors import Interrupted, interruptible
from ldvrl_runtime.fileio import check_outputs, output_lock
from ldvrl_runtime.io import RecordedSource, make_sink, source_factory, source_names
from ldvrl_runtime.io.dispatch import open_sensor_source
from ldvrl_runtime.io.flight_mcap import FlightRecorder, check_record_path, require_mcap
from ldvrl_runtime.io.mavlink import LinkLost
from ldvrl_runtime.io.mavlink_wire import MavlinkOptions
from ldvrl_runtime.paths import shipped_or_given
from ldvrl_runtime.pipeline import FaultPolicy, Tracker, serve
from ldvrl_runtime.policy import OnnxPolicy
from ldvrl_runtime.provenance import peak_rss_bytes, result_record, rss_bytes, write_json_atomic
from ldvrl_runtime.seeds import parse_seeds
from ldvrl_runtime.stats import bootstrap_ci

__all__ = ["app", "main", "parse_seeds", "shipped_or_given", "summarize"]

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False,
                  help="ldvrl-run: the deployable tracker runtime (numpy + OpenCV + ONNX Runtime only).")

#: Default episodes of the simulator source (recordings default to all of theirs).
SIM_EPISODES = 20
#: ``--mavlink`` default: the simulator vehicle's end (``--source sim-mavlink``); PX4 SITL is udpin:0.0.0.0:14540.
DEFAULT_MAVLINK = "udpout:127.0.0.1:14540"


def _version(value: bool) -> None:
    if not value:
        return
    import onnxruntime as ort  # lazy: loaded by the first ORT session, not by --help

    typer.echo(f"ldvrl_runtime {ldvrl_runtime.__version__}")
    typer.echo(f"numpy {np.__version__}, opencv {cv2.__version__}, onnxruntime {ort.__version__}")
    typer.echo(f"sources: {', '.join(source_names()) or 'none installed'} (and files: recordings .npz, "
               "ROS 2 bags .mcap/.db3, videos, image folders; camera:N)")
    raise typer.Exit()


def _open_source(source: str, policy: Any, episodes: int | None, seeds: list[int], *, detector: str = "seg",
                 detector_input: str | None = None, topics: dict[str, str | None] | None = None,
                 mavlink: str | None = None) -> tuple[Any, str]:
    """(the Source, where outcomes come from: "closed_loop", "recording" (a replay's recorded outcomes), "stream"
    (the outcomes a camera stream's publisher sends: ``sim serve``), or "none" for live / unlabelled
    streams; :func:`outcomes_label`). Real sensors (bags, videos, image folders, cameras) go through THE dispatch
    of ``ldvrl_runtime.io.dispatch.open_sensor_source``; then recordings; then the installed source names."""
    kind = get_detector(detector).frame_kind(DetectorOptions(input_kind=detector_input or policy.spec.input_kind))
    sensor = open_sensor_source(source, policy.spec, policy_kind=policy.spec.input_kind, detector_name=detector,
                                detector_kind=kind, topics=topics, episodes=episodes)
    if sensor is not None:
        return sensor, outcomes_label(sensor)
    named = ", ".join(f"--{kind}-topic {t}" for kind, t in (topics or {}).items() if t)
    if named:
        raise ValueError(f"{named}: topics belong to ROS 2 bags; {source} is not one")
    p = shipped_or_given(Path(source), "datasets") if source.endswith(".npz") else Path(source)
    if p.suffix == ".npz" or p.is_file():
        rec = RecordedSource(p, episodes)
        if rec.recording.spec != policy.spec:
            raise ValueError(f"{p} holds frames {rec.recording.spec.to_dict()}, the model reads "
                             f"{policy.spec.to_dict()}")
        return rec, "recording"
    factory = source_factory(source)
    # `mavlink`: the sink's link, so a source that plays the vehicle (sim-mavlink) listens on its other end
    return factory(spec=policy.spec, speeds=policy.speeds, episodes=episodes or SIM_EPISODES, seeds=seeds,
                   mavlink=mavlink), "closed_loop"


def outcomes_label(sensor: Any) -> str:
    """Where a sensor source's episode outcomes come from: its own ``outcomes_from`` ("stream" for the ZeroMQ
    camera), else "recording" when it has outcomes (a bag with episode events), else "none"."""
    named = getattr(sensor, "outcomes_from", None)
    if named is not None:
        return str(named)
    return "recording" if getattr(sensor, "has_outcomes", False) else "none"


def _mavlink_options(sink: str, connection: str, rate_hz: float, wait_s: float, request_mode: str | None,
                     heartbeat_timeout_s: float, frame_timeout_s: float, action: str, action_after_s: float) -> Any:
    """The mavlink sink's checked options (None for the other sinks, which refuse the link-only options)."""
    if sink != "mavlink":
        if connection != DEFAULT_MAVLINK or request_mode is not None:
            raise ValueError(f"--mavlink and --request-mode are options of --sink mavlink, not --sink {sink}")
        return None
    return MavlinkOptions(connection=connection, rate_hz=rate_hz, wait_s=wait_s,
                          heartbeat_timeout_s=heartbeat_timeout_s, frame_timeout_s=frame_timeout_s,
                          frame_timeout_action=action, frame_timeout_action_after_s=action_after_s,
                          request_mode=request_mode)


def summarize(records: list[dict[str, Any]], tracker_report: dict[str, Any], *, outcomes_from: str,
              n_boot: int = 10_000) -> dict[str, Any]:
    """The run's summary: success rate with its bootstrap 95% CI, lengths, latency, faults, agreement."""
    if not records:
        raise ValueError("no episode finished: nothing to summarise")
    succ = [float(r["success"]) for r in records if r.get("success") is not None]
    stages = tracker_report["stages"]
    total = stages.get("total", {})
    compared = sum(r["compared"] for r in records)
    outcomes: dict[str, int] = {}
    for r in records:
        outcomes[str(r.get("outcome"))] = outcomes.get(str(r.get("outcome")), 0) + 1
    return {
        "episodes": len(records),
        "success_rate": float(np.mean(succ)) if succ else None,
        "success_ci95": list(bootstrap_ci(succ, n_boot=n_boot)) if succ else None,
        "outcomes_from": outcomes_from,
        "outcomes": outcomes,
        "mean_length": float(np.mean([r["length"] for r in records])),
        "decisions": int(sum(r["decisions"] for r in records)),
        "p50_ms": total.get("p50_ms"),
        "p99_ms": total.get("p99_ms"),
        "stages": {k: {m: v[m] for m in ("n", "p50_ms", "p90_ms", "p99_ms", "mean_ms")} for k, v in stages.items()},
        "faults": tracker_report["faults"],
        "agreement": (sum(r["agreed"] for r in records) / compared) if compared else None,
        "compared_decisions": compared,
    }


def _print_summary(s: dict[str, Any], title: str) -> None:
    t = Table(title=title)
    t.add_column("metric")
    t.add_column("value", justify="right")
    if s["success_rate"] is not None:
        lo, hi = s["success_ci95"]
        t.add_row(f"success rate ({s['outcomes_from']})", f"{s['success_rate']:.3f}  [95% CI {lo:.3f}, {hi:.3f}]")
    t.add_row("episodes / decisions", f"{s['episodes']} / {s['decisions']}")
    t.add_row("mean episode length", f"{s['mean_length']:.1f}")
    if s["agreement"] is not None:
        t.add_row("agreement with recorded actions", f"{s['agreement']:.4f} of {s['compared_decisions']}")
        if s["agreement"] < 1.0:  # the recording's uint8 depth codes, not a fault: say so where it is read
            t.add_row("", "expected below 1: the recording keeps uint8 depth codes (+-0.04 m), which flip "
                          "near-tie decisions (docs/runtime.md, recordings)")
    for name, v in s["stages"].items():
        t.add_row(f"{name} p50 / p99 ms", f"{v['p50_ms']:.3f} / {v['p99_ms']:.3f}")
    faults = {k: v for k, v in s["faults"].items() if v}
    t.add_row("frame faults", ", ".join(f"{k} {v}" for k, v in faults.items()) or "none")
    if s.get("vehicle"):
        v = s["vehicle"]
        t.add_row("vehicle (mavlink)", f"{v.get('autopilot_name')} system {v['system']}, mode {v['mode']} "
                  f"(seen: {', '.join(v['modes_seen'])})")
    if s.get("recording"):
        r = s["recording"]
        t.add_row("recording (MCAP)", f"{r['path']}: {sum(r['messages'].values())} messages on "
                  f"{len(r['messages'])} channels")
    t.add_row("process RSS now / peak (MB)", f"{s['rss_mb']:.0f} / {s['peak_rss_mb']:.0f}")
    Console().print(t)


@app.command(cls=OneLineErrorsCommand)
def run(
    model: Path = typer.Option(..., "--model", help="Exported policy (.onnx), e.g. weights/dqn.onnx."),
    detector: str = typer.Option("seg", help="Detector from the runtime registry: seg (the segmentation mask), "
                                 "yolov4-tiny or yolov4 (the shipped trained model when there is one, else seeded "
                                 "untrained weights; the summary says which)."),
    detector_input: str | None = typer.Option(None, help="Frames a YOLO detector reads: rgb or depth [default: "
                                              "the model's]."),
    detector_seed: int | None = typer.Option(None, min=0, help="Run the seeded UNTRAINED YOLO of this seed even "
                                             "when a trained one is shipped (timing only)."),
    source: str = typer.Option("sim", help="'sim' (the embedded simulator, closed loop), a recording .npz, a ROS 2 "
                               "bag (folder, .mcap or .db3), a video file, an image folder, or camera:N (OpenCV "
                               "device N); docs/flight.md 'Sensor sources'."),
    depth_topic: str | None = typer.Option(None, help="A bag's depth image topic (16UC1 / 32FC1) [default: its only "
                                           "one]."),
    rgb_topic: str | None = typer.Option(None, help="A bag's colour image topic (rgb8 / bgr8) [default: its only "
                                         "one]."),
    episodes: int | None = typer.Option(None, min=1, help=f"Episodes (sim: default {SIM_EPISODES}; recording: all)."),
    seeds: str = typer.Option("0", help="Evaluation seeds of the sim source, e.g. 0,1,2 or 0-2 (as evaluate)."),
    sink: str = typer.Option("null", help="Where commands go: print, jsonl (with --sink-out), null or mavlink "
                             "(an autopilot over --mavlink; docs/flight.md)."),
    sink_out: Path | None = typer.Option(None, help="The jsonl sink's file (never overwritten)."),
    mavlink: str = typer.Option(DEFAULT_MAVLINK, help="The mavlink sink's pymavlink connection: udpin:HOST:PORT, "
                                "udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a serial /dev/ttyACM0[,BAUD] "
                                "(PX4 SITL: udpin:0.0.0.0:14540)."),
    mavlink_rate: float = typer.Option(20.0, help="Set-points per second on the wire, repeated between decisions "
                                       "(2 < rate <= 50)."),
    mavlink_wait: float = typer.Option(10.0, help="Seconds to wait for the autopilot's heartbeat (and for a "
                                       "requested mode)."),
    request_mode: str | None = typer.Option(None, help="Ask the vehicle for offboard (PX4) or guided (ArduCopter) "
                                            "after 1 s of streaming [default: never change mode; never arms]."),
    heartbeat_timeout: float = typer.Option(3.0, help="No autopilot heartbeat for this many seconds: stop "
                                            "streaming, exit 1."),
    frame_timeout: float = typer.Option(0.5, help="No camera frame for this many seconds: the stream hovers."),
    frame_timeout_action: str = typer.Option("hold", help="Then, after --frame-timeout-action-after more seconds: "
                                             "hold (keep streaming zero), land or return."),
    frame_timeout_action_after: float = typer.Option(2.0, help="Seconds of frame-timeout Hover before that action."),
    lost_hover_after: int | None = typer.Option(None, min=1, help="Hover from the N-th consecutive decision without "
                                                "a target box [default: off; 1 with --sink mavlink]."),
    max_horizontal_mps: float = typer.Option(
        ActionSpeeds.horizontal_mps, help="Speed envelope: the largest horizontal speed any sink sends, m/s (at most "
        f"{SPEED_CEILING.horizontal_mps:g}, the hard ceiling; a model beyond the ceiling is refused, one beyond this "
        "is clamped and counted).", rich_help_panel="Speed envelope"),
    max_vertical_mps: float = typer.Option(
        ActionSpeeds.vertical_mps, help=f"The largest |vertical speed|, m/s (at most {SPEED_CEILING.vertical_mps:g}).",
        rich_help_panel="Speed envelope"),
    max_yaw_rate_dps: float = typer.Option(
        ActionSpeeds.yaw_rate_dps, help=f"The largest |yaw rate|, deg/s (at most {SPEED_CEILING.yaw_rate_dps:g}).",
        rich_help_panel="Speed envelope"),
    threads: int = typer.Option(1, min=1, help="ONNX Runtime intra-op threads (policy and ORT detectors; at most "
                                "4 per usable CPU)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out / --sink-out file."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of the table."),
    out: Path | None = typer.Option(None, help="Also write the result record (every episode) here (new file)."),
    record: Path | None = typer.Option(None, help="Also record the flight for Foxglove as a new .mcap file: "
                                       "depth / RGB frames, box, action, Q-values, set-points, poses (extra "
                                       "[foxglove]; docs/flight.md 'Recording a flight for Foxglove')."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar (stderr)."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the runtime's version, its libraries and installed sources."),
) -> None:
    """Fly an exported DQN: success rate with 95% CI, per-stage latency, frame faults (or replay agreement)."""
    seed_list = parse_seeds(seeds)
    threads = check_threads(threads)
    envelope = SpeedEnvelope(max_horizontal_mps, max_vertical_mps, max_yaw_rate_dps)
    if record is not None:  # never replaced, --force or not
        check_record_path(record)
        require_mcap()
    check_outputs([("--out", out, "file"), ("--sink-out", sink_out, "file"), ("--record", record, "file")],
                  force=force)
    with interruptible(), contextlib.ExitStack() as locks:
        for option, path in (("--out", out), ("--sink-out", sink_out), ("--record", record)):
            if path is not None:  # held for the run: a second ldvrl-run writing the same file is refused
                locks.enter_context(output_lock(path, option))
        if force and sink_out is not None:
            sink_out.unlink(missing_ok=True)  # the jsonl sink streams into a new file
        _run(model=model, detector=detector, detector_input=detector_input, detector_seed=detector_seed,
             source=source, topics={"depth": depth_topic, "rgb": rgb_topic}, episodes=episodes, seed_list=seed_list,
             sink=sink, sink_out=sink_out, envelope=envelope,
             mav_opts=_mavlink_options(sink, mavlink, mavlink_rate, mavlink_wait, request_mode, heartbeat_timeout,
                                       frame_timeout, frame_timeout_action, frame_timeout_action_after),
             mavlink=mavlink, lost_hover_after=lost_hover_after, threads=threads, as_json=as_json, out=out,
             record=record, progress=progress)


def _run(*, model: Path, detector: str, detector_input: str | None, detector_seed: int | None, source: str,
         topics: dict[str, str | None], episodes: int | None, seed_list: list[int], sink: str,
         sink_out: Path | None, envelope: SpeedEnvelope, mav_opts: Any, mavlink: str, lost_hover_after: int | None,
         threads: int, as_json: bool, out: Path | None, record: Path | None, progress: bool) -> None:
    """The run of ``ldvrl-run`` once its options are checked and its outputs locked."""
    if lost_hover_after is None and sink == "mavlink":
        lost_hover_after = 1  # the env's lost_after_steps: a vehicle does not fly on without its target
    model = shipped_or_given(model, "weights")
    policy = OnnxPolicy(model, intra_op_threads=threads)
    clamped = envelope.check_model(policy.speeds, str(model))  # beyond the hard ceiling: refused here
    if clamped:
        typer.echo(f"ldvrl-run: the model's table is faster than the speed envelope; the sink clamps "
                   f"({'; '.join(clamped)}) and counts each clamped command", err=True)
    make_detector, fixed_detector = detector_maker(detector, policy.spec, threads, detector_input, detector_seed)
    detector_model = model_summary(detector, DetectorOptions(
        input_kind=detector_input or policy.spec.input_kind, seed=detector_seed, threads=threads))
    src, outcomes_from = _open_source(source, policy, episodes, seed_list, detector=detector,
                                      detector_input=detector_input, topics=topics,
                                      mavlink=mavlink if sink == "mavlink" else None)
    tracker = Tracker(fixed_detector, policy, policy.spec, policy.speeds,
                      faults=FaultPolicy(lost_hover_after=lost_hover_after))
    n_total = getattr(src, "n_episodes", None) or len(getattr(src, "env_seeds", [])) or None
    bar_ctx, advance = _progress(progress and not as_json and sink != "print", n_total)
    finished: list[dict[str, Any]] = []

    def on_episode(rec: dict[str, Any]) -> None:
        finished.append(rec)
        if advance is not None:
            advance(rec)

    def partial(**why: Any) -> None:
        """The record of a run that stopped early: the episodes that finished, the sink's counts and events."""
        if out is not None:
            write_json_atomic(out, result_record("ldvrl-run", {
                **why, "episodes": len(finished), "per_episode": finished, "sink": snk.describe(),
                "faults": tracker.report()["faults"]}, config={"model": str(model), "source": source, "sink": sink,
                "mavlink": mav_opts.describe() if mav_opts else None, "envelope": envelope.describe()},
                seed=seed_list[0]))

    snk = make_sink(sink, out=sink_out, stream=sys.stderr if as_json else None, mavlink=mav_opts,
                    speeds=policy.speeds, envelope=envelope)
    recorder = None if record is None else FlightRecorder(record, poses=getattr(src, "poses", None), info={
        "command": "ldvrl-run", "model": model.name, "source": source, "detector": detector, "sink": sink})
    try:
        # SIGINT / SIGTERM unwind through here: the sink's close writes its final Hover, the recorder keeps the file
        with bar_ctx, snk, (recorder if recorder is not None else contextlib.nullcontext()):
            records = serve(src, tracker, snk, detector_for=make_detector, on_episode=on_episode, recorder=recorder)
    except LinkLost as exc:
        partial(link_lost=str(exc))
        raise
    except Interrupted as exc:
        partial(interrupted=True, reason=exc.reason)
        raise exc.with_message(f"{len(finished)} finished episode(s) " + (
            f"written to {out} (interrupted: true)" if out is not None else "not written (no --out)") + (
            f"; the flight so far recorded in {record}" if record is not None else "")) from None
    summary = summarize(records, tracker.report(), outcomes_from=outcomes_from)
    if sink == "mavlink":
        summary["vehicle"] = snk.describe()["vehicle"]
    if recorder is not None:
        summary["recording"] = recorder.describe()
    # the whole process: ORT, the detector, the source (the simulator's PyBullet too, when it is the source)
    summary["rss_mb"] = round(rss_bytes() / 2**20, 1)
    summary["peak_rss_mb"] = round(max(peak_rss_bytes(), rss_bytes()) / 2**20, 1)
    config = {"model": str(model), "detector": detector, "source": source, "episodes": episodes, "seeds": seed_list,
              "sink": sink, "mavlink": mav_opts.describe() if mav_opts else None, "envelope": envelope.describe(),
              "record": str(record) if record is not None else None, "lost_hover_after": lost_hover_after,
              "threads": threads,
              "detector_input": detector_input, "detector_seed": detector_seed,
              "detector_model": detector_model}
    results = {**summary, "policy": policy.describe(), "source": src.describe(), "sink": snk.describe(),
               "fault_policy": tracker.report()["fault_policy"], "per_episode": records}
    if out is not None:
        write_json_atomic(out, result_record("ldvrl-run", results, config=config, seed=seed_list[0]))
    if as_json:
        typer.echo(json.dumps({**summary, "config": config, "policy": policy.describe()}, indent=2))
        return
    _print_summary(summary, f"ldvrl-run: {model.name} on {source} (detector {detector_model})")


def _progress(enabled: bool, total: int | None) -> tuple[Any, Any]:
    """(context manager, per-episode callback) of a rich progress bar on stderr (a no-op when disabled)."""
    if not enabled:
        return contextlib.nullcontext(), None
    bar = Progress(TextColumn("ldvrl-run"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[last]}"),
                   TimeElapsedColumn(), console=Console(stderr=True), transient=True)
    task = bar.add_task("episodes", total=total, last="")

    def advance(rec: dict[str, Any]) -> None:
        bar.update(task, advance=1, last=str(rec.get("outcome")))

    return bar, advance


def main() -> None:
    app()
