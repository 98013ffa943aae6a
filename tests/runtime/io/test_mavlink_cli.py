"""``ldvrl-run --sink mavlink`` through typer's CliRunner against the fake autopilot: options, errors, a replay."""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pytest
from fake_autopilot import FakeAutopilot
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/runtime: the hand-made policy and recording
from cli_output import one_line_error  # noqa: E402
from policy_models import write_policy  # noqa: E402
from run_fixtures import known_recording  # noqa: E402

import ldvrl_runtime.cli as run_cli  # noqa: E402
from ldvrl_runtime.io import EpisodeStart, Frame  # noqa: E402

runner = CliRunner()
TABLE = {(0.0, 2.0, 0.0, 0.0), (0.0, -2.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.785398), (0.0, 0.0, 0.0, -0.785398),
         (0.0, 0.0, -1.0, 0.0), (0.0, 0.0, 1.0, 0.0), (2.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)}  # body NED, 6 places


def run(*args: object):
    return runner.invoke(run_cli.app, [str(a) for a in args])


@pytest.fixture()
def files(tmp_path):
    return write_policy(tmp_path / "p.onnx"), known_recording(tmp_path / "rec.npz")


@pytest.fixture()
def ap():
    fake = FakeAutopilot()
    yield fake
    fake.close()


@pytest.mark.parametrize(("args", "named"), [
    (["--mavlink", "bogus"], "--mavlink connection 'bogus' is not one this sink opens"),
    (["--mavlink", "127.0.0.1:14540"], "'127.0.0.1:14540'"),
    (["--mavlink", "udpout:127.0.0.1:99999"], "port in 1-65535"),
    (["--mavlink", "udpout:999.1.1.1:1"], "'999.1.1.1' is not an IPv4 address"),
    (["--mavlink-rate", "2"], "--mavlink-rate 2.0 Hz is out of range"),
    (["--mavlink-rate", "51"], "--mavlink-rate 51.0 Hz is out of range"),
    (["--frame-timeout", "0"], "--frame-timeout must be a positive number of seconds, got 0.0"),
    (["--frame-timeout-action", "crash"], "unknown --frame-timeout-action 'crash'"),
    (["--request-mode", "auto"], "unknown --request-mode 'auto'"),
])
def test_bad_mavlink_options_are_one_line_and_exit_2_before_the_model_loads(args, named):
    res = run("--model", "no-such-model.onnx", "--sink", "mavlink", *args)
    assert named in one_line_error(res)


def test_a_planted_program_named_as_the_link_is_refused_and_never_run(files, tmp_path):
    # pymavlink runs an existing file whose path holds /bin/: the sink must never hand it one
    base = Path(tempfile.mkdtemp(dir="/dev/shm" if Path("/dev/shm").is_dir() else None))
    try:
        (base / "bin").mkdir()
        marker = tmp_path / "ran"
        program = base / "bin" / "px4"
        program.write_text(f"#!/bin/sh\ntouch {marker}\n")
        program.chmod(0o755)
        model, rec = files
        for conn in (f"{program},57600", "/dev/../" + str(program).lstrip("/")):
            line = one_line_error(run("--model", model, "--source", rec, "--sink", "mavlink", "--mavlink", conn,
                                      "--mavlink-wait", "0.3", "--no-progress"))
            assert repr(conn) in line
        assert not marker.exists()
    finally:
        shutil.rmtree(base)


@pytest.mark.parametrize("args", [["--mavlink", "udpin:0.0.0.0:14540"], ["--request-mode", "offboard"]])
def test_link_options_without_the_mavlink_sink_are_refused(args):
    line = one_line_error(run("--model", "no-such-model.onnx", "--sink", "null", *args))
    assert line == "error: --mavlink and --request-mode are options of --sink mavlink, not --sink null"


def test_lost_hover_after_zero_is_a_parser_error():
    assert "--lost-hover-after" in one_line_error(run("--model", "m.onnx", "--lost-hover-after", "0"))


def test_no_autopilot_is_one_line_and_exit_1(files):
    fake = FakeAutopilot()
    fake.beating = False
    try:
        model, rec = files
        res = run("--model", model, "--source", rec, "--sink", "mavlink", "--mavlink", fake.out,
                  "--mavlink-wait", "0.3", "--no-progress")
        assert res.exit_code == 1, res.output
        assert res.output.strip().splitlines() == [f"error: no autopilot heartbeat on {fake.out} within 0.3 s"]
    finally:
        fake.close()


def test_a_replay_streams_to_the_autopilot_and_reports_its_mode(files, ap):
    model, rec = files
    res = run("--model", model, "--source", rec, "--sink", "mavlink", "--mavlink", ap.out, "--mavlink-rate", "50",
              "--json", "--no-progress")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["vehicle"]["mode"] == "POSCTL" and out["vehicle"]["autopilot_name"] == "PX4"
    assert out["config"]["mavlink"]["connection"] == ap.out and out["config"]["lost_hover_after"] == 1
    # run_fixtures: decision 2 (episode 1, step 0) has no target: with --sink mavlink it hovers (lost after 1)
    assert out["faults"]["target_lost_hover"] == 1
    assert out["agreement"] == 0.5  # 3 of 4 agreed before; the hover replaced recorded MoveRight (0)
    time.sleep(0.05)
    sps = ap.setpoints()
    assert sps and all(tuple(round(v, 6) + 0.0 for v in (r.msg.vx, r.msg.vy, r.msg.vz, r.msg.yaw_rate)) in TABLE
                       for r in sps)
    last = sps[-1].msg
    assert (last.vx, last.vy, last.vz, last.yaw_rate) == (0, 0, 0, 0)  # the final zero
    assert ap.messages("COMMAND_LONG") == []  # no mode change, no arming, unless asked


def test_request_mode_offboard_from_the_command_line(files, ap):
    model, rec = files
    res = run("--model", model, "--source", rec, "--sink", "mavlink", "--mavlink", ap.out, "--request-mode",
              "offboard", "--json", "--no-progress")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["vehicle"]["modes_seen"] == ["POSCTL", "OFFBOARD"]


def test_a_refused_mode_is_one_line_exit_1(files):
    fake = FakeAutopilot(mode_result=4)  # MAV_RESULT_FAILED
    try:
        model, rec = files
        res = run("--model", model, "--source", rec, "--sink", "mavlink", "--mavlink", fake.out, "--request-mode",
                  "offboard", "--no-progress")
        assert res.exit_code == 1, res.output
        assert res.output.strip().splitlines() == [f"error: the vehicle on {fake.out} refused OFFBOARD: "
                                                   f"MAV_RESULT_FAILED"]
    finally:
        fake.close()


class EndlessCamera:
    """A live source: one decide frame every 20 ms, for up to 3 s (the link is lost long before)."""

    def __init__(self, spec):
        self.spec = spec

    def __iter__(self):
        import numpy as np

        yield EpisodeStart(0, target_id=1, frame_period_s=0.1)
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 3.0:
            k += 1
            yield Frame(0.1 * k, depth_m=np.full((self.spec.height, self.spec.width), 5.0, np.float32),
                        seg=np.zeros((self.spec.height, self.spec.width), np.int32), decide=True)
            time.sleep(0.02)

    def describe(self):
        return {"name": "endless"}


def test_a_lost_heartbeat_ends_the_run_with_exit_1_and_the_result_says_so(files, tmp_path, monkeypatch):
    fake = FakeAutopilot(heartbeat_hz=20.0)
    try:
        monkeypatch.setattr(run_cli, "_open_source", lambda source, policy, *a, **k: (EndlessCamera(policy.spec),
                                                                                    "closed_loop"))
        model, _ = files
        dest = tmp_path / "result.json"

        def stop_beating():
            time.sleep(0.3)
            fake.beating = False

        import threading

        threading.Thread(target=stop_beating, daemon=True).start()
        t0 = time.monotonic()
        res = run("--model", model, "--source", "live", "--sink", "mavlink", "--mavlink", fake.out,
                  "--heartbeat-timeout", "0.2", "--out", dest, "--no-progress")
        assert time.monotonic() - t0 < 2.5  # it ended on the loss, not when the camera stopped
        assert res.exit_code == 1, res.output
        assert res.output.strip().splitlines()[-1].startswith("error: autopilot heartbeat lost: none for ")
        record = json.loads(dest.read_text())
        assert record["kind"] == "ldvrl-run"
        body = record["results"]
        assert body["link_lost"].startswith("autopilot heartbeat lost") and body["episodes"] == 0
        assert [e["event"] for e in body["sink"]["events"]][-1] == "heartbeat_lost"
    finally:
        fake.close()


def test_without_pymavlink_the_sink_names_the_extra(files, monkeypatch):
    monkeypatch.setitem(sys.modules, "pymavlink", None)  # `from pymavlink import mavutil` now fails
    model, rec = files
    line = one_line_error(run("--model", model, "--source", rec, "--sink", "mavlink", "--no-progress"))
    assert line == "error: the mavlink sink needs pymavlink, which is not installed: pip install 'ldvrl-bench[mavlink]'"
