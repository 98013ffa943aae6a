"""The closed loop over real MAVLink: the shipped DQN flies the same actions to the same outcomes as in-process.

In-process: ``SimSource`` takes each command through ``actuate``. Over MAVLink: the ``sim-mavlink``
source has no ``actuate``; the tracker's commands leave through the runtime's MAVLink sink over UDP
(a free port), the sim vehicle receives them, maps them back to actions and steps the env.
"""

from __future__ import annotations

import io
import threading
import time

import pytest
from pymavlink import mavutil

from ldvrl_bench.sim.mavlink_source import SimMavlinkSource, make_sim_mavlink_source
from ldvrl_bench.sim.mavlink_vehicle import VehicleConfig
from ldvrl_bench.sim.source import SimSource
from ldvrl_runtime.actions import Action, ActionSpeeds
from ldvrl_runtime.detectors import SegMaskDetector
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io import ActionLog, ClosedLoopSource, EpisodeEnd, Frame, make_sink, source_factory
from ldvrl_runtime.io.mavlink_wire import MavlinkOptions
from ldvrl_runtime.paths import shipped_file
from ldvrl_runtime.pipeline import Tracker, serve
from ldvrl_runtime.policy import OnnxPolicy
from ldvrl_runtime.seeds import eval_env_seeds


def seg_for(ev):
    return SegMaskDetector(target_id=ev.target_id)


@pytest.fixture(scope="module")
def policy():
    return OnnxPolicy(shipped_file("dqn.onnx"))


def test_sim_mavlink_is_registered_and_not_a_closed_loop_source():
    assert source_factory("sim-mavlink") is make_sim_mavlink_source
    src = make_sim_mavlink_source(spec=FrameSpec(), speeds=ActionSpeeds(), episodes=1, mavlink="udpin:127.0.0.1:14599")
    try:
        assert not isinstance(src, ClosedLoopSource) and not hasattr(src, "actuate")
        # the sink listens (udpin) -> the vehicle sends to it (udpout)
        assert src.vehicle.connection_string == "udpout:127.0.0.1:14599"
        assert src.env_seeds == eval_env_seeds([0], 1)
    finally:
        src.close()
    with pytest.raises(ValueError, match="episodes must be >= 1, got 0"):
        make_sim_mavlink_source(spec=FrameSpec(), speeds=ActionSpeeds(), episodes=0)
    with pytest.raises(ValueError, match="stepping must be one of .* got 'warp'"):
        SimMavlinkSource([1], FrameSpec(), ActionSpeeds(), stepping="warp")


def test_over_mavlink_the_dqn_takes_the_in_process_actions_to_the_same_outcomes(policy):
    seeds = eval_env_seeds([0], 2)
    reference = SimSource(seeds, policy.spec, policy.speeds)
    log = ActionLog()
    expected = serve(reference, Tracker(None, policy, policy.spec, policy.speeds), log, detector_for=seg_for)
    assert len(set(log.actions)) >= 3, "the reference flight should use several actions to make this a test"

    with SimMavlinkSource(seeds, policy.spec, policy.speeds, vehicle_connection="udpin:127.0.0.1:0") as src:
        # the runtime's sink, as `ldvrl-run --sink mavlink --request-mode offboard` builds it
        opts = MavlinkOptions(f"udpout:127.0.0.1:{src.vehicle.port}", rate_hz=50.0, request_mode="offboard")
        with make_sink("mavlink", mavlink=opts, speeds=policy.speeds) as sink:
            got = serve(src, Tracker(None, policy, policy.spec, policy.speeds), sink, detector_for=seg_for)
        assert [a for a, _ in src.flown] == log.actions
        assert {why for _, why in src.flown} == {"offboard"}
        assert [(r["outcome"], r["success"], r["length"]) for r in got] == \
            [(r["outcome"], r["success"], r["length"]) for r in expected]
        assert src.counts["answer_timeouts"] == 0
        counts = src.vehicle.describe()["counts"]
        assert counts["offboard_entered"] == 1 and counts["offboard_rejected"] == 0
        assert counts["ignored_frame"] + counts["ignored_mask"] + counts["ignored_target"] + counts["off_table"] == 0
        assert len(src.command_latency_ms) == len(log.actions)  # one frame -> set-point latency per decision
        assert sink.describe()["vehicle"]["mode"] == "OFFBOARD"


class Stale:
    """A companion that keeps OFFBOARD alive with a stale set-point (time 0) and never answers a frame."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.conn.mav.set_position_target_local_ned_send(0, 1, 1, 8, 0x05C7, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0)
            time.sleep(0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.conn.close()


def _drain(src) -> list:
    return list(src)


def test_no_answer_within_the_timeout_is_a_hover_step_counted():
    env = {"max_steps": 2, "success_steps": 2}
    with SimMavlinkSource([3], FrameSpec(), ActionSpeeds(), env, vehicle_connection="udpin:127.0.0.1:0",
                          vehicle=VehicleConfig(start_in_offboard=True), answer_timeout_s=0.2) as src:
        companion = Stale(src.vehicle.port)
        try:
            events = _drain(src)
        finally:
            companion.close()
    end = events[-1]
    assert isinstance(end, EpisodeEnd) and end.length == 2
    # the stale set-point (time 0, MoveForward) keeps OFFBOARD but answers neither step (frames at 0.5 s, 1.0 s)
    assert src.flown == [(int(Action.HOVER), "no_setpoint")] * 2
    assert src.counts["answer_timeouts"] == 2 and src.command_latency_ms == []


def test_without_offboard_the_vehicle_holds_and_says_so_once():
    log = io.StringIO()
    env = {"max_steps": 2, "success_steps": 2}
    with SimMavlinkSource([3], FrameSpec(), ActionSpeeds(), env, vehicle_connection="udpin:127.0.0.1:0",
                          answer_timeout_s=0.1, offboard_wait_s=0.2, log=log) as src:
        events = _drain(src)
    assert [type(e).__name__ for e in events].count("Frame") == 2 * 5
    assert src.flown == [(int(Action.HOVER), "hold_mode")] * 2
    assert src.counts["offboard_waits"] == 1 and src.counts["offboard_wait_timeouts"] == 1
    assert src.vehicle.counts["hold_steps"] == 2
    lines = log.getvalue().splitlines()
    assert lines == ["sim-mavlink: the vehicle is in AUTO.LOITER, not OFFBOARD: it holds position (ask for "
                     "OFFBOARD: ldvrl-run --request-mode offboard)"]


def test_the_frame_clock_runs_on_over_episodes(policy):
    env = {"max_steps": 1, "success_steps": 1}
    with SimMavlinkSource([3, 5], policy.spec, policy.speeds, env, vehicle_connection="udpin:127.0.0.1:0",
                          answer_timeout_s=0.05, offboard_wait_s=0.0, log=None) as src:
        frames = [e.timestamp_s for e in src if isinstance(e, Frame)]
    # episode 0: one step, frames at 0.1..0.5; it ends at 1.0 s; episode 1 starts at origin (1 + 2) * 0.5 = 1.5 s
    assert frames == [0.1, 0.2, 0.3, 0.4, 0.5, 1.6, 1.7, 1.8, 1.9, 2.0]


def test_realtime_stepping_flies_the_newest_set_point_every_action_duration(policy):
    env = {"max_steps": 3, "success_steps": 3}
    seeds = eval_env_seeds([0], 1)
    with SimMavlinkSource(seeds, policy.spec, policy.speeds, env, vehicle_connection="udpin:127.0.0.1:0",
                          vehicle=VehicleConfig(start_in_offboard=True), stepping="realtime") as src:
        opts = MavlinkOptions(f"udpout:127.0.0.1:{src.vehicle.port}", rate_hz=20.0)
        with make_sink("mavlink", mavlink=opts, speeds=policy.speeds) as sink:
            t0 = time.monotonic()
            records = serve(src, Tracker(None, policy, policy.spec, policy.speeds), sink, detector_for=seg_for)
            wall = time.monotonic() - t0
    assert records[0]["length"] == len(src.flown) == src.vehicle.counts["offboard_steps"] + \
        src.vehicle.counts["hold_steps"]
    assert wall >= records[0]["length"] * 0.5  # the env waits for the wall clock, not for the set-point


def test_ldvrl_run_flies_sim_mavlink_on_a_non_default_link():
    """`ldvrl-run --mavlink udpout:...:PORT` must reach the sim vehicle on that port: the source listens on the
    sink's other end (the CLI passes the connection to the source factory)."""
    import json
    import socket

    from typer.testing import CliRunner

    from ldvrl_runtime.cli import app

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # free now; the vehicle binds it next (a race only with another binder)
    res = CliRunner().invoke(app, ["--model", "weights/dqn.onnx", "--source", "sim-mavlink", "--sink", "mavlink",
                                   "--mavlink", f"udpout:127.0.0.1:{port}", "--request-mode", "offboard",
                                   "--episodes", "1", "--seeds", "0", "--json", "--no-progress"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout[res.stdout.index("{"):])
    # evaluation seed 0, episode 0 (env seed 1): the shipped DQN succeeds in 50 decisions in-process
    # (docs/results/mavlink-t1/mavlink.json: in_process outcomes[0] "success", lengths[0] 50)
    assert out["episodes"] == 1 and out["success_rate"] == 1.0 and out["decisions"] == 50
