"""`ldvrl-bench bench mavlink`: the closed loop over MAVLink vs in-process, on the same env seeds.

Both loops fly the same exported policy through the runtime's ``Tracker`` with the ``seg`` detector:

* **in-process**: ``SimSource``; the command reaches the world through ``actuate``.
* **MAVLink**: the ``sim-mavlink`` source (lock-step) and the runtime's ``MavlinkSink`` on one UDP link on
  127.0.0.1 (a free port), OFFBOARD requested by the sink as ``ldvrl-run --request-mode offboard`` does.

What is measured:

* success rate (bootstrap 95% CI) of each and whether every decision took the same action (it must:
  the MAVLink path changes how a command travels, not which one is chosen);
* **frame -> command latency** per decision: from handing the ``decide`` frame to the tracker to the
  command reaching the world. In-process that is the tracker's decision plus ``serve``'s hand-back
  (``actuate``); over MAVLink it ends when the vehicle receives the first set-point carrying that
  decision, so it adds the sink's stream slot (the set-point leaves at the next 1 / rate_hz slot, on
  average half a period), pymavlink packing and the UDP hop. The tracker's own decision time
  (``total`` stage) is reported for both.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ldvrl_bench.sim.mavlink_source import SimMavlinkSource
from ldvrl_bench.sim.source import SimSource
from ldvrl_runtime.detectors import SegMaskDetector
from ldvrl_runtime.fileio import write_json_atomic, write_text_atomic
from ldvrl_runtime.io import ActionLog
from ldvrl_runtime.io.mavlink import MavlinkSink
from ldvrl_runtime.io.mavlink_wire import MavlinkOptions
from ldvrl_runtime.pipeline import Tracker, serve
from ldvrl_runtime.policy import OnnxPolicy
from ldvrl_runtime.stats import bootstrap_ci
from ldvrl_runtime.timing import TimingResult


def _latency(samples_ms: Sequence[float]) -> dict[str, Any] | None:
    if not samples_ms:
        return None
    s = TimingResult(list(samples_ms)).summary()
    s.pop("samples_ms")
    return s


def _loop_summary(records: list[dict[str, Any]], tracker_report: dict[str, Any],
                  latency_ms: Sequence[float]) -> dict[str, Any]:
    succ = [float(bool(r["success"])) for r in records]
    total = tracker_report["stages"].get("total", {})
    return {"episodes": len(records), "success_rate": float(np.mean(succ)), "success_ci95": list(bootstrap_ci(succ)),
            "outcomes": [r["outcome"] for r in records], "lengths": [r["length"] for r in records],
            "decisions": int(sum(r["decisions"] for r in records)),
            "frame_to_command_ms": _latency(latency_ms),
            "decide_ms": {k: total.get(k) for k in ("n", "p50_ms", "p99_ms", "mean_ms")}}


def run_mavlink_bench(model: str | Path, *, env_seeds: Sequence[int], rate_hz: float = 20.0, threads: int = 1,
                      stepping: str = "lockstep", progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Fly ``model`` in-process and over MAVLink on ``env_seeds``; the comparison (module docstring).

    ``stepping="lockstep"`` steps the world as soon as the answer arrives, so decisions come faster than a real
    vehicle's (one per 0.5 s) and the sink's rate limit (``rate_hz`` decisions a second) shows up in the latency;
    ``"realtime"`` steps every 0.5 s of wall time, as a vehicle does: its latency is the one a flight sees.

    Raises:
        ValueError: a bad rate (2 < rate_hz <= 50) or model.
        CommandFailure: the MAVLink link did not come up (no heartbeat, OFFBOARD refused).
    """
    MavlinkOptions("udpout:127.0.0.1:14540", rate_hz=rate_hz)  # the rate's check, before any work
    say = progress or (lambda line: None)
    policy = OnnxPolicy(model, intra_op_threads=threads)
    seeds = [int(s) for s in env_seeds]

    def seg_for(ev: Any) -> SegMaskDetector:
        return SegMaskDetector(target_id=int(ev.target_id))

    say(f"in-process: {len(seeds)} episodes")
    t0 = time.perf_counter()
    ref = SimSource(seeds, policy.spec, policy.speeds)
    log = ActionLog()
    ref_tracker = Tracker(None, policy, policy.spec, policy.speeds)
    ref_records = serve(ref, ref_tracker, log, detector_for=seg_for)
    ref_wall = time.perf_counter() - t0

    say(f"over MAVLink (UDP 127.0.0.1, {rate_hz:g} Hz set-points): {len(seeds)} episodes")
    t0 = time.perf_counter()
    with SimMavlinkSource(seeds, policy.spec, policy.speeds, vehicle_connection="udpin:127.0.0.1:0",
                          log=None, stepping=stepping) as src:
        opts = MavlinkOptions(f"udpout:127.0.0.1:{src.vehicle.port}", rate_hz=rate_hz, request_mode="offboard")
        mav_tracker = Tracker(None, policy, policy.spec, policy.speeds)
        with MavlinkSink(opts, policy.speeds) as sink:
            link_up_s = time.perf_counter() - t0
            mav_records = serve(src, mav_tracker, sink, detector_for=seg_for)
        sink_report = sink.describe()
        source_report = src.describe()
        flown = [a for a, _ in src.flown]
        reasons = [why for _, why in src.flown]
        mav_latency = list(src.command_latency_ms)
    mav_wall = time.perf_counter() - t0

    in_proc = _loop_summary(ref_records, ref_tracker.report(), ref.command_latency_ms)
    over = _loop_summary(mav_records, mav_tracker.report(), mav_latency)
    n = min(len(flown), len(log.actions))
    differing = sum(a != b for a, b in zip(flown, log.actions, strict=False)) + abs(len(flown) - len(log.actions))
    added = {}
    if in_proc["frame_to_command_ms"] and over["frame_to_command_ms"]:
        added = {f"{q}_ms": over["frame_to_command_ms"][f"{q}_ms"] - in_proc["frame_to_command_ms"][f"{q}_ms"]
                 for q in ("p50", "p99", "mean")}
    return {
        "model": str(model), "env_seeds": seeds, "rate_hz": rate_hz, "threads": threads, "stepping": stepping,
        "in_process": {**in_proc, "wall_s": round(ref_wall, 2)},
        "mavlink": {**over, "wall_s": round(mav_wall, 2), "link_up_s": round(link_up_s, 2),
                    "vehicle_flew": {r: reasons.count(r) for r in sorted(set(reasons))},
                    "source": {k: source_report[k] for k in ("stepping", "counts", "vehicle")},
                    "sink": {k: sink_report.get(k) for k in ("counts", "vehicle", "events", "link_lost")}},
        "same_actions": differing == 0, "compared_decisions": n, "differing_decisions": differing,
        "same_outcomes": in_proc["outcomes"] == over["outcomes"] and in_proc["lengths"] == over["lengths"],
        "success_equal": in_proc["success_rate"] == over["success_rate"],
        "added_latency_ms": added,
    }


def _ms(d: dict[str, Any] | None, key: str) -> str:
    return "-" if not d or d.get(key) is None else f"{d[key]:.3f}"


def markdown(record: dict[str, Any]) -> str:
    """The result as Markdown: one row per loop, then the equality and the added latency."""
    res, m = record["results"], record["machine"]
    rows = [("in-process (`actuate`)", res["in_process"]),
            (f"MAVLink (UDP, {res['rate_hz']:g} Hz set-points, {res.get('stepping', 'lockstep')})", res["mavlink"])]
    lines = ["# Closed loop over MAVLink vs in-process", "",
             f"Machine: {m.get('cpu_model')}, {m.get('usable_cpus')} usable CPUs; model `{res['model']}`; "
             f"{len(res['env_seeds'])} episodes on env seeds {res['env_seeds'][0]}...{res['env_seeds'][-1]}.", ""]
    if record.get("config", {}).get("command"):
        lines += [f"Command: `{record['config']['command']}`", ""]
    lines += ["| loop | success rate [95% CI] | decisions | frame -> command p50 / p99 ms | "
              "tracker decision p50 / p99 ms | wall s |", "|---|---|---|---|---|---|"]
    for name, r in rows:
        lo, hi = r["success_ci95"]
        f2c, dec = r["frame_to_command_ms"], r["decide_ms"]
        lines.append(f"| {name} | {r['success_rate']:.3f} [{lo:.3f}, {hi:.3f}] | {r['decisions']} | "
                     f"{_ms(f2c, 'p50_ms')} / {_ms(f2c, 'p99_ms')} | {_ms(dec, 'p50_ms')} / {_ms(dec, 'p99_ms')} | "
                     f"{r['wall_s']} |")
    add = res["added_latency_ms"]
    lines += ["", f"- Same action at every decision: **{'yes' if res['same_actions'] else 'NO'}** "
                  f"({res['compared_decisions']} decisions compared, {res['differing_decisions']} differ); "
                  f"same outcomes and lengths: {'yes' if res['same_outcomes'] else 'NO'}.",
              f"- Added latency of the MAVLink path (frame -> set-point received by the vehicle, minus frame -> "
              f"actuate): p50 +{_ms(add, 'p50_ms')} ms, p99 +{_ms(add, 'p99_ms')} ms (a new decision waits only "
              f"while the previous one is less than a period, {1000 / res['rate_hz']:.0f} ms, old: lock-step "
              f"decisions come faster than that, real-time ones every 500 ms).",
              f"- The vehicle flew: {res['mavlink']['vehicle_flew']}; link up (heartbeat, 1 s stream, OFFBOARD) in "
              f"{res['mavlink']['link_up_s']} s.", ""]
    return "\n".join(lines)


def write_outputs(out_dir: str | Path, record: dict[str, Any]) -> list[Path]:
    """``mavlink.json`` (the result record) and ``mavlink.md``, atomically."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [write_json_atomic(out / "mavlink.json", record), write_text_atomic(out / "mavlink.md", markdown(record))]
