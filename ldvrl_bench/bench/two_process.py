"""`ldvrl-bench sim compare`: the real topology, two processes, against the in-process lock-step loop.

* **in-process**: ``SimSource`` (the command comes back through ``actuate``), the runtime's ``Tracker`` with the
  ``seg`` detector, on the evaluation env seeds.
* **two processes**: ``ldvrl-bench sim serve --model M`` (the world on the wall clock, a MAVLink vehicle on
  ``udpout:127.0.0.1:P``, the camera on ZeroMQ) and ``ldvrl-run --model M --source zmq:tcp://127.0.0.1:C
  --sink mavlink --mavlink udpin:127.0.0.1:P --request-mode offboard`` (its default failsafes), started as
  subprocesses on free loopback ports, on the same env seeds.

Measured: success of each (bootstrap 95% CI), outcome per env seed, and the two-process **frame -> set-point
latency**: from ``sim serve`` handing the decide frame to its publisher to its vehicle receiving the first
set-point that carries that decision (one process's clock: camera PUB -> ZeroMQ -> ``ldvrl-run`` decides ->
MAVLink sink -> UDP -> vehicle).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ldvrl_bench.bench.mavlink import _loop_summary
from ldvrl_bench.sim.source import SimSource
from ldvrl_runtime.detectors import SegMaskDetector
from ldvrl_runtime.errors import CommandFailure
from ldvrl_runtime.io import ActionLog
from ldvrl_runtime.pipeline import Tracker, serve
from ldvrl_runtime.policy import OnnxPolicy
from ldvrl_runtime.seeds import eval_env_seeds
from ldvrl_runtime.stats import bootstrap_ci


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_two_process(model: str | Path, *, seeds: Sequence[int], episodes: int, work_dir: str | Path,
                    timeout_s: float = 3600.0, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Both loops on ``eval_env_seeds(seeds, episodes)``; the comparison (module docstring). The two processes'
    own result files are written in ``work_dir`` (serve.json, run.json).

    Raises:
        CommandFailure: a process failed or ran past ``timeout_s`` (its stderr tail named).
    """
    say = progress or (lambda line: None)
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    policy = OnnxPolicy(model)
    env_seeds = eval_env_seeds(list(seeds), episodes)
    seed_text = ",".join(str(s) for s in seeds)

    say(f"in-process: {episodes} episodes")
    t0 = time.perf_counter()
    ref = SimSource(env_seeds, policy.spec, policy.speeds)
    ref_tracker = Tracker(None, policy, policy.spec, policy.speeds)
    ref_records = serve(ref, ref_tracker, ActionLog(),
                        detector_for=lambda ev: SegMaskDetector(target_id=int(ev.target_id)))
    in_proc = {**_loop_summary(ref_records, ref_tracker.report(), ref.command_latency_ms),
               "wall_s": round(time.perf_counter() - t0, 2)}

    udp, camera, control = _free_port(socket.SOCK_DGRAM), _free_port(socket.SOCK_STREAM), _free_port(socket.SOCK_STREAM)
    serve_out, run_out = work / "serve.json", work / "run.json"
    for f in (serve_out, run_out):
        f.unlink(missing_ok=True)
    py = [sys.executable, "-c"]
    serve_cmd = [*py, "from ldvrl_bench.cli import main; main()", "sim", "serve", "--model", str(model),
                 "--mavlink", f"udpout:127.0.0.1:{udp}", "--camera", f"tcp://127.0.0.1:{camera}",
                 "--control", f"tcp://127.0.0.1:{control}", "--episodes", str(episodes), "--seeds", seed_text,
                 "--offboard-wait", "60", "--out", str(serve_out)]
    run_cmd = [*py, "from ldvrl_runtime.cli import main; main()", "--model", str(model),
               "--source", f"zmq:tcp://127.0.0.1:{camera}", "--sink", "mavlink", "--mavlink", f"udpin:127.0.0.1:{udp}",
               "--request-mode", "offboard", "--out", str(run_out), "--json"]
    say(f"two processes: sim serve + ldvrl-run, {episodes} episodes in real time")
    t0 = time.perf_counter()
    procs = {"sim serve": subprocess.Popen(serve_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)}
    procs["ldvrl-run"] = subprocess.Popen(run_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    outputs: dict[str, tuple[str, str]] = {}
    try:
        for name, p in procs.items():
            left = max(1.0, timeout_s - (time.perf_counter() - t0))
            outputs[name] = p.communicate(timeout=left)
    except subprocess.TimeoutExpired:
        raise CommandFailure(f"the two-process loop ran past {timeout_s:g} s") from None
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    for name, p in procs.items():
        if p.returncode != 0:
            tail = (outputs.get(name, ("", ""))[1] or "").strip().splitlines()[-3:]
            raise CommandFailure(f"{name} exited {p.returncode}: {' | '.join(tail)}")
    wall = time.perf_counter() - t0
    served = json.loads(serve_out.read_text())["results"]
    ran = json.loads(run_out.read_text())["results"]
    per = served["per_episode"]
    succ = [float(bool(r["success"])) for r in per]
    two = {"episodes": len(per), "success_rate": sum(succ) / len(succ) if succ else None,
           "success_ci95": list(bootstrap_ci(succ)) if succ else None,
           "outcomes": [r["outcome"] for r in per], "lengths": [r["length"] for r in per],
           "frame_to_setpoint_ms": served["frame_to_setpoint_ms"],
           "decide_ms": {k: ran["stages"]["total"][k] for k in ("n", "p50_ms", "p99_ms", "mean_ms")},
           "wall_s": round(wall, 2), "source_counts": served["source"]["counts"],
           "vehicle_counts": served["source"]["vehicle"]["counts"],
           "ldvrl_run_success_rate": ran["success_rate"], "ldvrl_run_faults": ran["faults"],
           "commands": {"sim serve": serve_cmd[3:], "ldvrl-run": run_cmd[3:]}}
    same = [a == b for a, b in zip(in_proc["outcomes"], two["outcomes"], strict=False)]
    return {"model": str(model), "seeds": list(seeds), "env_seeds": env_seeds, "in_process": in_proc,
            "two_process": two, "same_outcome_episodes": int(sum(same)),
            "success_difference_points": None if two["success_rate"] is None else
            round(100 * (two["success_rate"] - in_proc["success_rate"]), 2)}
