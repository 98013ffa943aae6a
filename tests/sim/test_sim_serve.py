"""`ldvrl-bench sim serve`: episode control, free-velocity stepping, refusals of bad options."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_bench.sim.env import TrackingEnv
from ldvrl_bench.sim.mavlink_vehicle import VehicleConfig
from ldvrl_bench.sim.serve import ControlServer, ServedSim, serve
from ldvrl_runtime.actions import ActionSpeeds, VelocityCommand
from ldvrl_runtime.frames import FrameSpec

zmq = pytest.importorskip("zmq", reason="sim serve's camera needs pyzmq ([zmq] extra)")

from ldvrl_runtime.io.zmq_camera import CameraPublisher, control_request  # noqa: E402

LONG = {"lost_after_steps": 400, "max_steps": 400, "success_steps": 400}


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def until(predicate, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def test_control_resets_to_a_seed_and_stops_over_the_rep_socket():
    served = ServedSim([1, 3, 5], FrameSpec(), ActionSpeeds(), LONG, mavlink="udpin:127.0.0.1:0",
                       vehicle=VehicleConfig(start_in_offboard=True), offboard_wait_s=0.0, log=None)
    ctl = f"tcp://127.0.0.1:{free_tcp_port()}"
    pub = CameraPublisher(f"tcp://127.0.0.1:{free_tcp_port()}")
    control = ControlServer(served, ctl)
    records: list = []
    runner = threading.Thread(target=lambda: records.extend(serve(served, pub)), daemon=True)
    runner.start()
    try:
        assert until(lambda: served.status()["step"] >= 1)
        assert control_request(ctl, {"op": "bogus"}) == {"ok": False,
                                                         "error": "unknown request {'op': 'bogus'}: op is status, "
                                                                  "reset or stop"}
        assert control_request(ctl, {"op": "reset", "seed": -1})["ok"] is False
        answer = control_request(ctl, {"op": "reset", "seed": 11})
        assert answer["ok"] and answer["planned_seeds"] == [1, 11, 3, 5]
        assert until(lambda: served.status()["env_seed"] == 11 and served.status()["step"] >= 1)
        assert control_request(ctl, {"op": "stop"})["planned_seeds"] == [1, 11]
        control_request(ctl, {"op": "reset"})
        runner.join(timeout=10.0)
    finally:
        control.close()
        pub.close()
        served.close()
    assert not runner.is_alive()
    assert [(r["env_seed"], r["outcome"], r["success"]) for r in records] == [(1, "reset", False), (11, "reset", False)]
    assert pub.counts["episodes_started"] == 2 and pub.counts["frames"] >= 2 * 5 * 2  # reset frames + a step each


def test_the_served_world_flies_a_velocity_outside_the_action_table():
    served = ServedSim([1], FrameSpec(), ActionSpeeds(), LONG, mavlink="udpin:127.0.0.1:0",
                       vehicle=VehicleConfig(start_in_offboard=True), offboard_wait_s=0.0, log=None)
    try:
        slow_up = VelocityCommand(0.0, 0.0, 0.4, 0.0)  # no action of the table climbs at 0.4 m/s
        served.vehicle.command_for = lambda sp: (slow_up, "offboard")  # what the vehicle makes of the set-point
        it = iter(served)
        for ev in it:
            if type(ev).__name__ == "EpisodeStart":
                break
        z0 = float(served.env._uav.position[2])
        for _ in range(5 * 3):  # three steps' frames: each step flies the command once
            next(it)
        z2 = float(served.env._uav.position[2])
        cfg = served.config
    finally:
        served.close()
    env = TrackingEnv(config=cfg, obs_mode="full")  # the same world flown directly: 2 steps of the command
    try:
        env.reset(seed=1)
        assert float(env._uav.position[2]) == z0
        env.step_command(slow_up)
        env.step_command(slow_up)
        assert float(env._uav.position[2]) == z2  # exactly: the served world steps the env with it
    finally:
        env.close()
    assert z2 > z0 + 0.1 and len(served.flown) == 2 and all(c == slow_up for c, _ in served.flown)


@pytest.mark.parametrize(("args", "message"), [
    (["--camera", "foo"], "--camera 'foo' is not tcp://HOST:PORT"),
    (["--camera", "tcp://127.0.0.1:7000", "--control", "tcp://127.0.0.1:7000"], "both 'tcp://127.0.0.1:7000'"),
    (["--mavlink", "127.0.0.1:14540"], "'127.0.0.1:14540' is not one this sink opens"),
    (["--env-set", "max_steps=0"], "max_steps"),
])
def test_bad_options_are_one_line_and_exit_2(args, message):
    result = CliRunner().invoke(app, ["sim", "serve", *args])
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], result.output


def test_serve_records_the_frames_the_true_box_the_set_points_flown_and_the_poses(tmp_path):
    """`sim serve --record`: every published frame, and per step the set-point the vehicle flew (here a command off
    the table, so it is the vehicle's and not an action's), on the step's decide frame; no tracker, no decisions."""
    pytest.importorskip("mcap", reason="flight recordings are the [foxglove] extra")
    import json

    from mcap.reader import make_reader

    from ldvrl_runtime.io.flight_mcap import FlightRecorder

    served = ServedSim([1, 3], FrameSpec(), ActionSpeeds(), {**LONG, "max_steps": 2, "success_steps": 2},
                       mavlink="udpin:127.0.0.1:0", vehicle=VehicleConfig(start_in_offboard=True), offboard_wait_s=0.0,
                       log=None)
    slow_up = VelocityCommand(0.0, 0.0, 0.4, 0.0)
    served.vehicle.command_for = lambda sp: (slow_up, "offboard")
    pub = CameraPublisher(f"tcp://127.0.0.1:{free_tcp_port()}")
    out = tmp_path / "served.mcap"
    try:
        with FlightRecorder(out, poses=served.poses) as rec:
            records = serve(served, pub, recorder=rec)
    finally:
        pub.close()
        served.close()
    assert [(r["env_seed"], r["length"]) for r in records] == [(1, 2), (3, 2)]
    with open(out, "rb") as fh:
        msgs = [(c.topic, s.name, m.log_time, json.loads(m.data)) for s, c, m in make_reader(fh).iter_messages()]
    counts: dict[str, int] = {}
    for topic, _, _, _ in msgs:
        counts[topic] = counts.get(topic, 0) + 1
    assert counts == {"/episode": 4, "/camera/depth": 20, "/camera/rgb": 20, "/camera/annotations": 4,
                      "/vehicle/setpoint": 4, "/vehicle/pose": 4, "/target/pose": 4, "/scene": 4}
    assert pub.counts["frames"] == 20  # what was published is what was recorded
    depth = [t for topic, _, t, _ in msgs if topic == "/camera/depth"]
    setpoints = [(t, m) for topic, _, t, m in msgs if topic == "/vehicle/setpoint"]
    assert [t for t, _ in setpoints] == depth[4::5]  # each on its step's decide frame
    assert all((m["up_mps"], m["forward_mps"], m["source"]) == (pytest.approx(0.4), 0.0, "vehicle")
               for _, m in setpoints)
    boxes = [m for topic, _, _, m in msgs if topic == "/camera/annotations"]
    assert boxes[0]["points"] and boxes[0]["texts"][0]["text"] == "target (true box)"  # in view at the start
    # the served clock runs on over episodes (vehicle time since boot): frames 0.1 s apart within each
    assert all(b > a for a, b in zip(depth, depth[1:], strict=False))
    assert all(b - a == pytest.approx(100_000_000, abs=1_000) for a, b in zip(depth[:10], depth[1:10], strict=False))


def test_serve_refuses_an_existing_recording_in_one_line(tmp_path):
    kept = tmp_path / "f.mcap"
    kept.write_bytes(b"x")
    result = CliRunner().invoke(app, ["sim", "serve", "--record", str(kept)])
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0] == f"error: --record {kept} exists; a recording is never overwritten: " \
                                           "name a new file", result.output
    assert kept.read_bytes() == b"x"
