"""The MAVLink conventions, by hand: type mask, body-NED signs of the 8 actions, time stamps, modes, strings."""

from __future__ import annotations

import math
import os
import shutil
import stat
import tempfile
from pathlib import Path

import pytest

from ldvrl_runtime.actions import Action, ActionSpeeds, VelocityCommand
from ldvrl_runtime.io import mavlink_wire as wire
from ldvrl_runtime.io.mavlink_wire import MavlinkOptions

QUARTER_PI = 0.7853981633974483  # 45 deg/s = pi/4 rad/s


def test_the_type_mask_ignores_position_acceleration_and_yaw():
    # ignore x, y, z (1 + 2 + 4 = 7), afx, afy, afz (64 + 128 + 256 = 448), yaw (1024): 7 + 448 + 1024 = 1479
    assert wire.VELOCITY_YAW_RATE_MASK == 1479 == 0x05C7
    # the velocity bits (8, 16, 32) and the yaw-rate bit (2048) are clear: those fields are used
    assert wire.VELOCITY_YAW_RATE_MASK & (8 | 16 | 32 | 2048) == 0
    assert wire.MAV_FRAME_BODY_NED == 8


# paper Table 1 at the default speeds (2 m/s, 1 m/s, 45 deg/s) in body NED: x forward, y right, z DOWN,
# yaw rate clockwise seen from above (a right turn is positive)
BODY_NED = {
    Action.MOVE_RIGHT: (0.0, 2.0, 0.0, 0.0),
    Action.MOVE_LEFT: (0.0, -2.0, 0.0, 0.0),
    Action.TURN_RIGHT: (0.0, 0.0, 0.0, QUARTER_PI),
    Action.TURN_LEFT: (0.0, 0.0, 0.0, -QUARTER_PI),
    Action.MOVE_UP: (0.0, 0.0, -1.0, 0.0),
    Action.MOVE_DOWN: (0.0, 0.0, 1.0, 0.0),
    Action.MOVE_FORWARD: (2.0, 0.0, 0.0, 0.0),
    Action.HOVER: (0.0, 0.0, 0.0, 0.0),
}


@pytest.mark.parametrize("action", list(Action), ids=lambda a: a.name)
def test_each_action_maps_to_its_body_ned_fields(action: Action):
    f = wire.setpoint_fields(ActionSpeeds().command(int(action)))
    assert (f["vx"], f["vy"], f["vz"], f["yaw_rate"]) == pytest.approx(BODY_NED[action], abs=1e-12)
    back = wire.command_from_fields(f["vx"], f["vy"], f["vz"], f["yaw_rate"])
    assert back == ActionSpeeds().command(int(action))


def test_fields_follow_the_speeds_not_constants():
    f = wire.setpoint_fields(ActionSpeeds(horizontal_mps=0.5, vertical_mps=0.25, yaw_rate_dps=90).command(4))
    assert f == {"vx": 0.0, "vy": 0.0, "vz": -0.25, "yaw_rate": 0.0}
    f = wire.setpoint_fields(VelocityCommand(0.0, 0.0, 0.0, math.pi / 2))
    assert f["yaw_rate"] == pytest.approx(1.5707963267948966)


@pytest.mark.parametrize(("t", "ms"), [(0.0, 0), (0.1, 100), (12.3456, 12346), (12.3454, 12345), (-0.2, 0),
                                       (float("nan"), 0), (4294967.295, 2**32 - 1), (5e6, 2**32 - 1),
                                       (float("inf"), 2**32 - 1), (float("-inf"), 0)])
def test_time_boot_ms_is_milliseconds_rounded_and_clamped_to_uint32(t: float, ms: int):
    assert wire.time_boot_ms(t) == ms


@pytest.mark.parametrize(("autopilot", "mav_type", "custom", "name"), [
    (12, 2, 6 << 16, "OFFBOARD"),                     # 393216: main mode 6
    (12, 2, 3 << 16, "POSCTL"),                       # 196608
    (12, 2, (4 << 16) | (3 << 24), "AUTO.LOITER"),    # 262144 + 50331648 = 50593792
    (12, 2, (4 << 16) | (6 << 24), "AUTO.LAND"),      # 262144 + 100663296
    (12, 2, (4 << 16) | (5 << 24), "AUTO.RTL"),
    (12, 2, (4 << 16) | (99 << 24), "AUTO.sub mode 99"),
    (12, 2, 11 << 16, "PX4 main mode 11"),
    (12, 2, (6 << 16) | 0xFFFF, "OFFBOARD"),          # the low 16 bits are reserved
    (3, 2, 4, "GUIDED"),
    (3, 13, 5, "LOITER"),                             # a hexarotor is a copter too
    (3, 2, 6, "RTL"),
    (3, 2, 9, "LAND"),
    (3, 2, 12, "ArduCopter mode 12"),                 # 12 is not a Copter mode
    (3, 1, 15, "ArduPilot (MAV_TYPE 1) mode 15"),     # a plane: its numbers mean other modes
    (0, 2, 7, "autopilot 0 custom_mode 7"),
])
def test_vehicle_mode_names_px4_and_arducopter_modes(autopilot: int, mav_type: int, custom: int, name: str):
    assert wire.vehicle_mode(autopilot, mav_type, custom) == name


def test_mode_requests_carry_the_custom_mode_flag_and_the_main_mode():
    assert wire.mode_request_params("offboard", 12) == (1.0, 6.0, 0.0)
    assert wire.mode_request_params("guided", 3) == (1.0, 4.0, 0.0)


def test_a_mode_request_for_the_other_autopilot_names_the_right_one():
    with pytest.raises(ValueError, match=r"offboard is PX4's; the vehicle is ArduPilot: use --request-mode guided"):
        wire.mode_request_params("offboard", 3)
    with pytest.raises(ValueError, match=r"guided is ArduPilot's; the vehicle is PX4: use --request-mode offboard"):
        wire.mode_request_params("guided", 12)
    with pytest.raises(ValueError, match=r"the vehicle is autopilot 0$"):
        wire.mode_request_params("guided", 0)
    with pytest.raises(ValueError, match="unknown --request-mode 'auto'"):
        wire.mode_request_params("auto", 12)


@pytest.mark.parametrize(("conn", "parsed"), [
    ("udpin:0.0.0.0:14540", ("udpin:0.0.0.0:14540", None)),
    ("udpout:127.0.0.1:14540", ("udpout:127.0.0.1:14540", None)),
    ("udp:127.0.0.1:14550", ("udp:127.0.0.1:14550", None)),
    ("tcp:localhost:5760", ("tcp:localhost:5760", None)),
    ("tcp:px4-sitl.local:5760", ("tcp:px4-sitl.local:5760", None)),
    ("tcpin:0.0.0.0:1", ("tcpin:0.0.0.0:1", None)),
    ("udpout:10.0.0.2:65535", ("udpout:10.0.0.2:65535", None)),
    ("udpout:255.255.255.254:9", ("udpout:255.255.255.254:9", None)),
    # a serial device is handed on as its real path; /dev/null is a character device every machine has
    ("/dev/null", ("/dev/null", 57600)),
    ("/dev/null,921600", ("/dev/null", 921600)),
    ("/dev/../dev/./null,115200", ("/dev/null", 115200)),
])
def test_connection_strings_that_open(conn: str, parsed: tuple[str, int | None]):
    assert wire.check_connection(conn) == parsed


@pytest.mark.parametrize(("conn", "says"), [
    ("bogus", "is not one this sink opens"),
    ("127.0.0.1:14540", "is not one this sink opens"),    # bare HOST:PORT: which direction?
    ("flight.tlog", "is not one this sink opens"),        # pymavlink would replay a log
    ("/bin/sh", "is not one this sink opens"),            # ... or run a program
    ("udpbcast:127.0.0.1:14550", "is not one this sink opens"),  # no broadcast
    ("mcast:", "is not one this sink opens"),             # no multicast
    ("udpin:14540", "needs HOST:PORT"),
    ("udpout:127.0.0.1:0", "port in 1-65535"),
    ("udpout:127.0.0.1:65536", "port in 1-65535"),
    ("tcp:127.0.0.1:http", "needs HOST:PORT"),
    ("udpout:999.1.1.1:1", "'999.1.1.1' is not an IPv4 address"),
    ("udpout:1.2.3:14540", "'1.2.3' is not an IPv4 address"),
    ("udpout:256.0.0.1:14540", "'256.0.0.1' is not an IPv4 address"),
    ("tcp:-bad-.host:5760", "'-bad-.host' is not an IPv4 address"),
    ("tcp:a..b:5760", "'a..b' is not an IPv4 address"),
    ("", "is empty"),
    ("/dev/null,0", "baud rate must be positive"),
    ("/dev/ldvrl-no-such-tty", "no such device '/dev/ldvrl-no-such-tty'"),
    ("/dev/shm", "'/dev/shm' is not a character device"),
    ("/dev/../etc/passwd", "resolves to '/etc/passwd', outside /dev"),
    ("/dev/stdin/../../etc/hostname", "outside /dev"),
])
def test_connection_strings_that_are_refused_name_the_string(conn: str, says: str):
    with pytest.raises(ValueError) as e:
        wire.check_connection(conn)
    assert repr(conn) in str(e.value) and says in str(e.value)


@pytest.mark.skipif(os.name == "nt", reason="COMn is a serial port on Windows")
def test_a_windows_port_name_is_refused_elsewhere_with_a_hint():
    # pymavlink would replay a file named COM3 in the working folder as a log
    with pytest.raises(ValueError, match=r"'COM3,57600'.*COMn ports are Windows' names"):
        wire.check_connection("COM3,57600")


@pytest.fixture()
def planted(tmp_path):
    """A program under a folder named bin in the world-writable /dev/shm, which writes a marker if run."""
    base = Path(tempfile.mkdtemp(dir="/dev/shm" if os.path.isdir("/dev/shm") else None))
    (base / "bin").mkdir()
    marker = tmp_path / "ran"
    program = base / "bin" / "autopilot"
    program.write_text(f"#!/bin/sh\ntouch {marker}\n")
    program.chmod(0o755)
    (base / "flight.tlog").write_bytes(b"\xfe" * 64)
    yield base, program, marker
    shutil.rmtree(base)


def test_planted_programs_and_logs_are_refused_and_never_run(planted):
    base, program, marker = planted
    climbing = "/dev/../" + str(program).lstrip("/")  # starts with /dev/, climbs out
    for conn in (str(program), f"{program},57600", climbing, str(base / "flight.tlog"),
                 f"/dev/../{str(base / 'flight.tlog').lstrip('/')}"):
        with pytest.raises(ValueError) as e:
            wire.check_connection(conn)
        assert repr(conn) in str(e.value)
    assert not marker.exists()


def test_a_device_node_in_a_folder_anyone_can_write_is_refused(tmp_path):
    if not os.path.isdir("/dev/shm"):
        pytest.skip("no /dev/shm here")
    node = Path(tempfile.mkdtemp(dir="/dev/shm")) / "ttyFAKE0"
    try:
        os.mknod(node, 0o600 | stat.S_IFCHR, os.makedev(1, 3))  # the same device as /dev/null
    except (PermissionError, OSError):
        shutil.rmtree(node.parent)
        pytest.skip("creating a device node needs root")
    try:
        with pytest.raises(ValueError, match="a folder others can write"):
            wire.check_connection(str(node))
    finally:
        shutil.rmtree(node.parent)


@pytest.mark.parametrize("rate", [2.5, 20, 50.0])
def test_rates_above_2_hz_up_to_50_are_accepted(rate: float):
    assert MavlinkOptions("udpin:0.0.0.0:14540", rate_hz=rate).rate_hz == rate


@pytest.mark.parametrize("rate", [2.0, 1, 0, -5, 50.01, float("nan"), float("inf")])
def test_rates_outside_2_to_50_hz_are_refused(rate: float):
    with pytest.raises(ValueError, match=rf"--mavlink-rate {rate!r} Hz is out of range.*2 < rate <= 50"):
        MavlinkOptions("udpin:0.0.0.0:14540", rate_hz=rate)


@pytest.mark.parametrize(("field", "value", "says"), [
    ("wait_s", 0.0, "--mavlink-wait must be a positive number of seconds, got 0.0"),
    ("heartbeat_timeout_s", -1.0, "--heartbeat-timeout must be a positive number of seconds, got -1.0"),
    ("frame_timeout_s", float("nan"), "--frame-timeout must be a positive number of seconds, got nan"),
    ("frame_timeout_action_after_s", -0.1, "--frame-timeout-action-after must be a number of seconds >= 0"),
    ("frame_timeout_action", "crash", "unknown --frame-timeout-action 'crash': choose one of hold, land, return"),
    ("request_mode", "auto", "unknown --request-mode 'auto': choose one of offboard, guided"),
    ("connection", "bogus", "'bogus' is not one this sink opens"),
])
def test_bad_options_are_refused_by_name(field: str, value: object, says: str):
    with pytest.raises(ValueError) as e:
        MavlinkOptions(**{"connection": "udpin:0.0.0.0:14540", field: value})  # type: ignore[arg-type]
    assert says in str(e.value)


def test_defaults_are_the_documented_ones():
    o = MavlinkOptions("udpin:0.0.0.0:14540")
    assert (o.rate_hz, o.wait_s, o.heartbeat_timeout_s, o.frame_timeout_s, o.frame_timeout_action,
            o.frame_timeout_action_after_s, o.request_mode) == (20.0, 10.0, 3.0, 0.5, "hold", 2.0, None)
    assert MavlinkOptions("udpin:0.0.0.0:14540", frame_timeout_action_after_s=0.0).frame_timeout_action_after_s == 0
