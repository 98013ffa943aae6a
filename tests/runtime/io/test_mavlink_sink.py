"""The MAVLink sink against a fake autopilot over real UDP: handshake, exact set-points, streaming, failsafes.

Each failsafe test injects its fault, watches the wire for the zero set-point (or the command) and
asserts a generous bound on the time from fault to it (a 20 Hz stream answers in about one period;
these are not timing benchmarks). ``LDVRL_FAILSAFE_LOG=FILE`` appends each measured time to FILE.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fake_autopilot import ARDUPILOT, FakeAutopilot, Received

from ldvrl_runtime.actions import Action, ActionSpeeds, VelocityCommand
from ldvrl_runtime.cli_errors import CommandFailure
from ldvrl_runtime.detectors import SegMaskDetector
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io import EpisodeEnd, EpisodeStart, Frame
from ldvrl_runtime.io.mavlink import LinkLost, MavlinkSink
from ldvrl_runtime.io.mavlink_wire import MavlinkOptions
from ldvrl_runtime.pipeline import FaultPolicy, Tracker, serve

SPEEDS = ActionSpeeds()
FORWARD = SPEEDS.command(int(Action.MOVE_FORWARD))
QUARTER_PI = 0.7853981633974483
SMALL = FrameSpec(width=8, height=6, n_frames=5, max_depth_m=10.0)


def measured(name: str, seconds: float) -> float:
    log = os.environ.get("LDVRL_FAILSAFE_LOG")
    if log:
        with open(log, "a", encoding="utf-8") as fh:
            fh.write(json.dumps({"failsafe": name, "s": round(seconds, 4)}) + "\n")
    return seconds


def is_zero(r: Received) -> bool:
    m = r.msg
    return r.type == "SET_POSITION_TARGET_LOCAL_NED" and (m.vx, m.vy, m.vz, m.yaw_rate) == (0, 0, 0, 0)


def fields(r: Received) -> tuple[float, float, float, float]:
    return r.msg.vx, r.msg.vy, r.msg.vz, r.msg.yaw_rate


@pytest.fixture()
def ap():
    fake = FakeAutopilot()
    yield fake
    fake.close()


def open_sink(fake: FakeAutopilot, **opts) -> MavlinkSink:
    return MavlinkSink(MavlinkOptions(fake.out, **{"rate_hz": 50.0, **opts}), SPEEDS)


def test_handshake_heartbeat_ids_and_the_setpoint_header():
    fake = FakeAutopilot(system=42)
    try:
        with open_sink(fake) as sink:
            assert sink.vehicle["system"] == 42 and sink.vehicle["mode"] == "POSCTL"
            assert sink.vehicle["autopilot_name"] == "PX4" and sink.vehicle["armed"] is True
            sink.tick(0.1)
            sink.send(FORWARD, 0.1, int(Action.MOVE_FORWARD))
            assert fake.wait_for(lambda r: r.type == "SET_POSITION_TARGET_LOCAL_NED" and r.msg.vx == 2.0)
            beats = fake.wait_for(lambda r: r.type == "HEARTBEAT" and r.msg.get_srcSystem() == 42)
        assert beats is not None
        hb = beats.msg
        # MAV_TYPE_ONBOARD_CONTROLLER 18, MAV_AUTOPILOT_INVALID 8, base 0, custom 0, MAV_STATE_ACTIVE 4, comp 191
        assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status) == (18, 8, 0, 0, 4)
        assert hb.get_srcComponent() == 191
        sp = [r for r in fake.setpoints() if r.msg.vx == 2.0][0].msg
        assert (sp.target_system, sp.target_component, sp.coordinate_frame, sp.type_mask) == (42, 1, 8, 1479)
        assert (sp.get_srcSystem(), sp.get_srcComponent()) == (42, 191)
        assert sp.time_boot_ms == 100  # the decision's time, 0.1 s
    finally:
        fake.close()


def test_each_action_leaves_with_its_exact_fields(ap):
    # body NED: vx forward, vy right, vz DOWN, yaw_rate right (clockwise from above); 2 m/s, 1 m/s, pi/4 rad/s
    expected = {0: (0, 2.0, 0, 0), 1: (0, -2.0, 0, 0), 2: (0, 0, 0, QUARTER_PI), 3: (0, 0, 0, -QUARTER_PI),
                4: (0, 0, -1.0, 0), 5: (0, 0, 1.0, 0), 6: (2.0, 0, 0, 0), 7: (0, 0, 0, 0)}
    with open_sink(ap) as sink:
        for a in range(8):
            t = 1.0 + a  # each decision at its own time: time_boot_ms 1000, 2000, ...
            sink.tick(t)
            sink.send(SPEEDS.command(a), t, a)
            r = ap.wait_for(lambda r, ms=round(t * 1000): r.type == "SET_POSITION_TARGET_LOCAL_NED"
                            and r.msg.time_boot_ms == ms)
            assert r is not None, f"action {a}: no set-point with time_boot_ms {round(t * 1000)}"
            assert fields(r) == pytest.approx(expected[a], abs=1e-7), a  # float32 on the wire
    assert sink.counts["refused"] == 0 and sink.counts["command"] == 8


def test_the_current_setpoint_repeats_at_the_rate_between_decisions(ap):
    with MavlinkSink(MavlinkOptions(ap.out, rate_hz=20.0, frame_timeout_s=5.0), SPEEDS) as sink:
        sink.tick(3.0)
        sink.send(FORWARD, 3.0, 6)
        first = ap.wait_for(lambda r: r.type == "SET_POSITION_TARGET_LOCAL_NED" and r.msg.time_boot_ms == 3000)
        assert first is not None
        time.sleep(1.0)
        window = [r for r in ap.setpoints(since=first.t) if r.t <= first.t + 1.0]
    # 20 Hz over 1 s: 21 slots at most (both ends of the window); a slow machine loses some, never adds
    assert 10 <= len(window) <= 21, len(window)
    assert all(r.msg.time_boot_ms == 3000 and r.msg.vx == 2.0 for r in window)  # repeats carry the decision time
    assert sink.counts["repeat"] >= len(window) - 1


def test_at_most_rate_hz_setpoints_leave_whatever_the_tracker_sends(ap):
    turn_left = SPEEDS.command(int(Action.TURN_LEFT))
    with MavlinkSink(MavlinkOptions(ap.out, rate_hz=20.0, frame_timeout_s=5.0), SPEEDS) as sink:
        time.sleep(0.06)  # let the first slot pass
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 0.5:  # thousands of decisions in half a second
            k += 1
            sink.tick(k * 1e-4)
            sink.send(FORWARD if k % 2 else turn_left, k * 1e-4, 6 if k % 2 else 3)
        t1 = time.monotonic()
    burst = [r for r in ap.setpoints() if t0 <= r.t <= t1]
    assert k > 100
    assert len(burst) <= 0.5 * 20 + 2, len(burst)  # 10 slots in 0.5 s, +1 for each end of the window
    assert sink.counts["superseded"] >= k - len(burst) - 2
    allowed = {(2.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, -0.785398), (0.0, 0.0, 0.0, 0.0)}  # -pi/4 to 6 places
    assert {tuple(round(v, 6) + 0.0 for v in fields(r)) for r in ap.setpoints()} <= allowed


def test_a_command_outside_the_action_table_leaves_as_hover_and_is_counted(ap):
    with open_sink(ap) as sink:
        for t, bad in ((1.0, VelocityCommand(3.0, 0.0, 0.0, 0.0)),             # faster than MoveForward
                       (2.0, VelocityCommand(2.0, 2.0, 0.0, 0.0)),             # two actions at once
                       (3.0, VelocityCommand(float("nan"), 0.0, 0.0, 0.0))):
            sink.tick(t)
            sink.send(bad, t, None)
            r = ap.wait_for(lambda r, ms=round(t * 1000): r.type == "SET_POSITION_TARGET_LOCAL_NED"
                            and r.msg.time_boot_ms == ms)
            assert r is not None and is_zero(r)
        assert sink.counts["refused"] == 3
    assert not any(r.msg.vx > 0 for r in ap.setpoints())


def test_no_frame_for_the_timeout_hovers_from_the_stream_thread(ap):
    with open_sink(ap, frame_timeout_s=0.3) as sink:
        # read the clock BEFORE the last frame: the sink's watchdog starts inside tick(), so this fault time is
        # never later than the sink's and the lower bound below cannot fail on a descheduled test thread
        fault = time.monotonic()
        sink.tick(5.0)  # the last frame: the source stalls, no more tick()
        sink.send(FORWARD, 5.0, 6)
        fwd = ap.wait_for(lambda r: r.type == "SET_POSITION_TARGET_LOCAL_NED" and r.msg.vx == 2.0)
        assert fwd is not None
        zero = ap.wait_for(lambda r: r.t > fwd.t and is_zero(r), timeout=2.0)
        assert zero is not None, "no zero set-point after the frames stopped"
        dt = measured("frame_timeout_hover", zero.t - fault)
        assert 0.3 - 0.02 < dt < 0.3 + 1.0, dt  # not before the timeout; about one 50 Hz period after it
        # the hover carries the time it was decided, on the source's clock: 5.0 s + about 0.3 s
        assert 5300 <= zero.msg.time_boot_ms <= 6300
        assert sink.counts["frame_timeout"] == 1 and sink.events[-1]["event"] == "frame_timeout"
        # frames come back: still Hover (no stale MoveForward) until the tracker decides again
        sink.tick(5.5)
        resumed = time.monotonic()
        time.sleep(0.1)
        assert all(is_zero(r) for r in ap.setpoints(since=resumed))
        sink.send(SPEEDS.command(int(Action.TURN_RIGHT)), 5.5, 2)
        r = ap.wait_for(lambda r: r.type == "SET_POSITION_TARGET_LOCAL_NED" and r.msg.time_boot_ms == 5500)
        assert r is not None and r.msg.yaw_rate == pytest.approx(QUARTER_PI, abs=1e-7)


@pytest.mark.parametrize(("action", "mav_cmd"), [("land", 21), ("return", 20)])
def test_a_longer_frame_timeout_sends_land_or_return_once_and_latches_hover(ap, action: str, mav_cmd: int):
    with open_sink(ap, frame_timeout_s=0.2, frame_timeout_action=action, frame_timeout_action_after_s=0.3) as sink:
        fault = time.monotonic()  # read before the last frame (see the test above)
        sink.tick(1.0)  # the last frame
        sink.send(FORWARD, 1.0, 6)
        fwd = ap.wait_for(lambda r: r.type == "SET_POSITION_TARGET_LOCAL_NED" and r.msg.vx == 2.0)
        assert fwd is not None
        cmd = ap.wait_for(lambda r: r.type == "COMMAND_LONG", timeout=2.0)
        assert cmd is not None and cmd.msg.command == mav_cmd
        assert (cmd.msg.target_system, cmd.msg.target_component) == (1, 1)
        dt = measured(f"frame_timeout_{action}", cmd.t - fault)
        assert 0.5 - 0.02 < dt < 0.5 + 1.0, dt  # 0.2 s + 0.3 s
        zero = ap.wait_for(lambda r: r.t > fwd.t and is_zero(r))
        assert zero is not None and zero.t < cmd.t  # Hover first, then the action
        # the autopilot has taken over: frames and decisions after that still leave as Hover
        sink.tick(2.0)
        sink.send(FORWARD, 2.0, 6)
        r = ap.wait_for(lambda r: r.type == "SET_POSITION_TARGET_LOCAL_NED" and r.msg.time_boot_ms == 2000)
        assert r is not None and is_zero(r)
        time.sleep(0.2)
    assert len(ap.messages("COMMAND_LONG")) == 1
    assert sink.counts["held_after_action"] == 1 and sink.counts["frame_timeout_action"] == 1


def test_hold_keeps_streaming_zero_and_sends_no_command(ap):
    with open_sink(ap, frame_timeout_s=0.1, frame_timeout_action="hold", frame_timeout_action_after_s=0.1) as sink:
        sink.tick(1.0)
        sink.send(FORWARD, 1.0, 6)
        assert ap.wait_for(lambda r: r.type == "SET_POSITION_TARGET_LOCAL_NED" and r.msg.vx == 2.0)
        fault = time.monotonic()
        time.sleep(0.6)
    late = ap.setpoints(since=fault + 0.35)
    assert late and all(is_zero(r) for r in late)
    assert ap.messages("COMMAND_LONG") == [] and sink.counts["frame_timeout_action"] == 0


def test_heartbeat_loss_stops_streaming_and_the_next_call_raises(ap, caplog):
    caplog.set_level(logging.ERROR, logger="ldvrl_runtime.io.mavlink")
    sink = open_sink(ap, heartbeat_timeout_s=0.3, frame_timeout_s=5.0)
    try:
        sink.tick(1.0)
        sink.send(FORWARD, 1.0, 6)
        assert ap.wait_for(lambda r: r.type == "SET_POSITION_TARGET_LOCAL_NED" and r.msg.vx == 2.0)
        ap.beating = False
        fault = time.monotonic()
        deadline = fault + 2.0
        while sink.lost is None and time.monotonic() < deadline:
            time.sleep(0.005)
        detected = time.monotonic()
        assert sink.lost is not None, "the loss was never noticed"
        last = ap.setpoints()[-1]
        dt = measured("heartbeat_lost_stop", last.t - fault)
        assert dt < 0.3 + 1.0, dt
        time.sleep(0.2)
        assert ap.setpoints(since=detected + 0.01) == []  # nothing streams after the loss
        with pytest.raises(LinkLost, match=r"^autopilot heartbeat lost: none for .* s \(limit 0.3 s\) on udpout:"):
            sink.tick(1.1)
        with pytest.raises(LinkLost):
            sink.send(FORWARD, 1.1, 6)
        assert [r.getMessage() for r in caplog.records] == [sink.lost]  # one line, once
        assert sink.describe()["link_lost"] == sink.lost
    finally:
        sink.close()


def test_on_a_shared_link_only_the_locked_vehicle_keeps_the_link_alive_or_is_targeted():
    """Two autopilots on one link (system 42, locked at the handshake; system 43 starts beating later): 43's
    heartbeats never re-target the set-points, and when 42 goes silent they do not keep the link alive."""
    fake = FakeAutopilot(system=42)
    sink = open_sink(fake, heartbeat_timeout_s=0.3, frame_timeout_s=5.0)
    try:
        assert sink.vehicle["system"] == 42
        fake.others = [43]
        sink.tick(1.0)
        sink.send(FORWARD, 1.0, 6)
        assert fake.wait_for(lambda r: r.type == "SET_POSITION_TARGET_LOCAL_NED" and r.msg.vx == 2.0)
        time.sleep(0.3)  # three of 43's beats (10 Hz) reach the sink while 42 still beats
        assert sink.lost is None and sink.vehicle["system"] == 42
        fake.beating = False  # 42 goes silent; 43 beats on
        deadline = time.monotonic() + 2.0
        while sink.lost is None and time.monotonic() < deadline:
            time.sleep(0.005)
        assert sink.lost is not None, "another system's heartbeats kept the link alive"
        assert sink.lost.startswith("autopilot heartbeat lost: none for ")
        sent = fake.setpoints()
        assert sent and {(r.msg.target_system, r.msg.target_component) for r in sent} == {(42, 1)}
        assert {r.msg.get_srcSystem() for r in sent} == {42}  # the companion speaks as part of vehicle 42
        assert sink.vehicle["system"] == 42
    finally:
        sink.close()
        fake.close()


def test_no_heartbeat_within_the_wait_is_one_failure_line():
    fake = FakeAutopilot()
    fake.beating = False
    try:
        t0 = time.monotonic()
        with pytest.raises(CommandFailure) as e:
            MavlinkSink(MavlinkOptions(fake.out, wait_s=0.3), SPEEDS)
        assert str(e.value) == f"no autopilot heartbeat on {fake.out} within 0.3 s"
        assert time.monotonic() - t0 < 2.0
    finally:
        fake.close()


def test_a_gcs_heartbeat_is_not_an_autopilot():
    fake = FakeAutopilot()
    fake.autopilot = 8  # MAV_AUTOPILOT_INVALID: a ground station or another companion computer
    try:
        with pytest.raises(CommandFailure, match="no autopilot heartbeat"):
            MavlinkSink(MavlinkOptions(fake.out, wait_s=0.3), SPEEDS)
    finally:
        fake.close()


def test_request_offboard_waits_a_second_of_streaming_then_sees_the_mode(ap):
    with open_sink(ap, request_mode="offboard") as sink:
        assert sink.vehicle["mode"] == "OFFBOARD" and sink.vehicle["modes_seen"] == ["POSCTL", "OFFBOARD"]
    cmd = ap.messages("COMMAND_LONG")
    assert len(cmd) == 1
    m = cmd[0].msg
    assert (m.command, m.param1, m.param2, m.param3) == (176, 1.0, 6.0, 0.0)
    first = ap.setpoints()[0]
    assert cmd[0].t - first.t >= 1.0 - 0.02  # PX4 wants the stream running before the switch


def test_request_guided_on_arducopter():
    fake = FakeAutopilot(autopilot=ARDUPILOT, custom_mode=5)  # LOITER
    try:
        with open_sink(fake, request_mode="guided") as sink:
            assert sink.vehicle["modes_seen"] == ["LOITER", "GUIDED"]
        m = fake.messages("COMMAND_LONG")[0].msg
        assert (m.command, m.param1, m.param2) == (176, 1.0, 4.0)
    finally:
        fake.close()


def test_a_refused_mode_is_one_failure_after_a_final_zero():
    fake = FakeAutopilot(mode_result=2)  # MAV_RESULT_DENIED
    try:
        with pytest.raises(CommandFailure, match=r"refused OFFBOARD: MAV_RESULT_DENIED$"):
            open_sink(fake, request_mode="offboard")
        time.sleep(0.05)
        assert is_zero(fake.setpoints()[-1])
    finally:
        fake.close()


def test_a_mode_that_never_shows_is_one_failure():
    fake = FakeAutopilot(mode_result=None)  # never answers
    try:
        with pytest.raises(CommandFailure, match=r"^no OFFBOARD on udpout:.* within 0.2 s \(ack: none, mode: POSCTL\)"):
            open_sink(fake, request_mode="offboard", wait_s=0.2)
    finally:
        fake.close()


def test_the_wrong_mode_for_the_autopilot_is_refused_before_asking(ap):
    with pytest.raises(CommandFailure, match="use --request-mode offboard"):
        open_sink(ap, request_mode="guided")
    assert ap.messages("COMMAND_LONG") == []


def test_close_sends_one_final_zero_and_nothing_after(ap):
    sink = open_sink(ap)
    sink.tick(1.0)
    sink.send(FORWARD, 1.0, 6)
    assert ap.wait_for(lambda r: r.type == "SET_POSITION_TARGET_LOCAL_NED" and r.msg.vx == 2.0)
    closing = time.monotonic()
    sink.close()
    sink.close()  # idempotent
    time.sleep(0.1)
    after = ap.setpoints(since=closing)
    assert after and is_zero(after[-1])
    n = len(ap.setpoints())
    time.sleep(0.1)
    assert len(ap.setpoints()) == n and sink.counts["failsafe"] == 1
    with pytest.raises(RuntimeError, match="closed"):
        sink.send(FORWARD, 2.0, 6)


class RaisingPolicy:
    """MoveForward, until ``fail_from`` calls have been made: then it raises (and notes when it first did)."""

    n_actions = 8

    def __init__(self, fail_from: int) -> None:
        self.calls, self.fail_from, self.raised_at = 0, fail_from, None

    def q_values(self, frames, bbox):
        self.calls += 1
        if self.calls > self.fail_from:
            self.raised_at = self.raised_at or time.monotonic()  # the first failure
            raise RuntimeError("the model's session failed")
        return np.array([0, 0, 0, 0, 0, 0, 1, 0], np.float32)

    def act(self, frames, bbox):
        return int(np.argmax(self.q_values(frames, bbox)))


def paced_source(visible: list[bool], period_s: float = 0.08):
    """One episode of decide frames (one per ``period_s`` of wall time), the target visible or not."""
    h, w = SMALL.height, SMALL.width
    yield EpisodeStart(0, target_id=7, frame_period_s=0.1)
    for k, vis in enumerate(visible):
        seg = np.zeros((h, w), np.int32)
        if vis:
            seg[1:3, 2:5] = 7
        yield Frame(0.1 * (k + 1), depth_m=np.full((h, w), 2.0, np.float32), seg=seg, decide=True)
        time.sleep(period_s)
    yield EpisodeEnd(0, "truncated", False, len(visible))


def test_a_model_error_reaches_the_wire_as_hover_never_the_stale_command(ap):
    policy = RaisingPolicy(fail_from=2)
    tr = Tracker(SegMaskDetector(target_id=7), policy, SMALL, SPEEDS)
    with open_sink(ap) as sink:
        serve(paced_source([True] * 4), tr, sink)
    # decisions at 0.1, 0.2 s fly forward; at 0.3 s the model raises: that decision leaves as Hover
    by_ms = {r.msg.time_boot_ms: fields(r) for r in ap.setpoints() if r.msg.time_boot_ms in (100, 200, 300, 400)}
    assert by_ms[100] == by_ms[200] == (2.0, 0, 0, 0)
    assert by_ms[300] == by_ms[400] == (0, 0, 0, 0)
    assert tr.faults["policy_error"] == 2
    first = next(r for r in ap.setpoints() if r.msg.time_boot_ms == 300)
    assert policy.raised_at is not None
    dt = measured("policy_error_hover", first.t - policy.raised_at)
    assert dt < 1.0, dt


def test_a_lost_target_reaches_the_wire_as_hover_and_decisions_resume(ap):
    tr = Tracker(SegMaskDetector(target_id=7), RaisingPolicy(fail_from=99), SMALL, SPEEDS,
                 faults=FaultPolicy(lost_hover_after=1))
    with open_sink(ap) as sink:
        serve(paced_source([True, False, True]), tr, sink)
    by_ms = {r.msg.time_boot_ms: fields(r) for r in ap.setpoints() if r.msg.time_boot_ms in (100, 200, 300)}
    assert by_ms == {100: (2.0, 0, 0, 0), 200: (0, 0, 0, 0), 300: (2.0, 0, 0, 0)}
    assert tr.faults["target_lost_hover"] == 1


CHILD = Path(__file__).with_name("mavlink_child.py")


@pytest.mark.parametrize(("sig", "code"), [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_signal_ends_the_process_with_a_final_zero_on_the_wire(ap, sig: str, code: int):
    import signal

    proc = subprocess.Popen([sys.executable, str(CHILD), ap.out], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "streaming"
        assert ap.wait_for(lambda r: r.type == "SET_POSITION_TARGET_LOCAL_NED" and r.msg.vx == 2.0, timeout=5.0)
        sent = time.monotonic()
        proc.send_signal(getattr(signal, sig))
        # 20 s: generous for a loaded 2-core CI machine (the exit itself takes ~20 ms; see the dt bound below)
        assert proc.wait(timeout=20) == code, proc.stderr.read() if proc.stderr else ""
        zero = ap.wait_for(lambda r: r.t > sent and is_zero(r), timeout=1.0)
        assert zero is not None, "no zero set-point after the signal"
        assert is_zero(ap.setpoints()[-1])
        dt = measured(f"{sig.lower()}_final_zero", zero.t - sent)
        assert dt < 1.0, dt
    finally:
        if proc.poll() is None:
            proc.kill()
