"""The MAVLink conventions of the offboard sink, as pure functions (no pymavlink, no sockets).

Everything here is a fact of the protocol or of the autopilots' documentation, written down once
and tested by hand; :mod:`ldvrl_runtime.io.mavlink` (the sink) and the simulator's vehicle bridge
both use it, so the two ends of the link cannot disagree.

* **Set-point**: ``SET_POSITION_TARGET_LOCAL_NED`` in ``MAV_FRAME_BODY_NED`` (8) with
  :data:`VELOCITY_YAW_RATE_MASK` = 0x05C7 = 1479: ignore x, y, z (1 | 2 | 4), ignore afx, afy, afz
  (64 | 128 | 256), ignore yaw (1024); use vx, vy, vz and yaw_rate. Body NED: x forward, y right,
  z down. So vx = forward, vy = right, vz = -up, and yaw_rate = yaw_right (NED yaw is clockwise
  seen from above, a right turn is positive), in m/s and rad/s: :func:`setpoint_fields`.
* ``time_boot_ms`` carries the time of the *decision* on the source's clock (:func:`time_boot_ms`).
* **Modes**: PX4 packs its mode in ``custom_mode`` as main mode in bits 16-23 and sub mode in bits
  24-31 (``px4_custom_mode.h``); ArduCopter's ``custom_mode`` is the mode number itself
  (ArduPilot's "Get and Set FlightMode"). :func:`vehicle_mode` names both;
  :func:`mode_request_params` gives ``MAV_CMD_DO_SET_MODE``'s params.
* **Connection strings**: :func:`check_connection` accepts the pymavlink network forms and real serial
  devices, and refuses everything pymavlink would open as a log file or run as a program.
"""

from __future__ import annotations

import math
import os
import re
import stat
from dataclasses import dataclass
from typing import Any

from ldvrl_runtime.actions import VelocityCommand

# -- MAVLink numbers (common.xml) ---------------------------------------------------------------------------
MAV_FRAME_BODY_NED = 8
#: ignore x, y, z (1|2|4), afx, afy, afz (64|128|256), yaw (1024): use vx, vy, vz and yaw_rate.
VELOCITY_YAW_RATE_MASK = 1 | 2 | 4 | 64 | 128 | 256 | 1024
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_STATE_ACTIVE = 4
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_SET_MODE = 176
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                    5: "IN_PROGRESS", 6: "CANCELLED"}
#: MAV_TYPE values of multirotors and helicopters (ArduCopter's vehicle types).
COPTER_TYPES = frozenset({2, 3, 4, 13, 14, 15, 29, 35})

# -- PX4 modes (px4_custom_mode.h: main mode in bits 16-23, sub mode in bits 24-31) ---------------------------
PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                  8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION"}
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
                      9: "PRECLAND", 10: "VTOL_TAKEOFF"}
PX4_MAIN_MODE_OFFBOARD = 6
# -- ArduCopter modes (custom_mode is the mode number; ArduCopter's mode.h / FLTMODE1) ----------------------
COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
                17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD",
                23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL"}
COPTER_MODE_GUIDED = 4

#: ``--request-mode`` name -> (the autopilot it belongs to, the mode name :func:`vehicle_mode` reports).
MODE_REQUESTS = {"offboard": (MAV_AUTOPILOT_PX4, "OFFBOARD"), "guided": (MAV_AUTOPILOT_ARDUPILOTMEGA, "GUIDED")}
#: ``--frame-timeout-action`` name -> the COMMAND_LONG it sends (None: keep streaming zero velocity).
FRAME_TIMEOUT_ACTIONS: dict[str, int | None] = {"hold": None, "land": MAV_CMD_NAV_LAND,
                                                "return": MAV_CMD_NAV_RETURN_TO_LAUNCH}
AUTOPILOT_NAMES = {MAV_AUTOPILOT_PX4: "PX4", MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}
UINT32_MAX = 2**32 - 1


def setpoint_fields(command: VelocityCommand) -> dict[str, float]:
    """The body-NED velocity fields of a set-point: vx forward, vy right, vz down (= -up), yaw_rate right."""
    forward, right, up, yaw_right = command
    return {"vx": float(forward), "vy": float(right), "vz": -float(up), "yaw_rate": float(yaw_right)}


def command_from_fields(vx: float, vy: float, vz: float, yaw_rate: float) -> VelocityCommand:
    """The inverse of :func:`setpoint_fields` (the vehicle's side of the link)."""
    return VelocityCommand(float(vx), float(vy), -float(vz) + 0.0, float(yaw_rate))


def time_boot_ms(t_s: float) -> int:
    """A source time in seconds as ``time_boot_ms``: milliseconds, rounded, clamped to uint32 (NaN -> 0)."""
    if not math.isfinite(t_s):
        return 0 if math.isnan(t_s) or t_s < 0 else UINT32_MAX
    return min(max(round(t_s * 1000.0), 0), UINT32_MAX)


def vehicle_mode(autopilot: int, mav_type: int, custom_mode: int) -> str:
    """A readable name of the vehicle's flight mode from its HEARTBEAT.

    PX4 (autopilot 12): ``OFFBOARD``, ``POSCTL``, ``AUTO.LOITER``... (main/sub modes of ``custom_mode``).
    ArduPilot (3) on a copter type: ``GUIDED``, ``LOITER``... Anything else: the numbers, named.
    """
    if autopilot == MAV_AUTOPILOT_PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        name = PX4_MAIN_MODES.get(main)
        if name is None:
            return f"PX4 main mode {main}"
        if main == 4:
            return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, f'sub mode {sub}')}"
        return name
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        if mav_type in COPTER_TYPES:
            return COPTER_MODES.get(custom_mode, f"ArduCopter mode {custom_mode}")
        return f"ArduPilot (MAV_TYPE {mav_type}) mode {custom_mode}"
    return f"autopilot {autopilot} custom_mode {custom_mode}"


def mode_request_params(request: str, autopilot: int) -> tuple[float, float, float]:
    """(param1, param2, param3) of ``MAV_CMD_DO_SET_MODE`` for ``--request-mode``.

    param1 = ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` (1); PX4 OFFBOARD: param2 = custom main mode 6,
    param3 = sub mode 0; ArduCopter GUIDED: param2 = mode number 4.

    Raises:
        ValueError: an unknown request, or one for the other autopilot (naming the one to use).
    """
    if request not in MODE_REQUESTS:
        raise ValueError(f"unknown --request-mode {request!r}: choose one of {', '.join(MODE_REQUESTS)}")
    want, _ = MODE_REQUESTS[request]
    if autopilot != want:
        have = AUTOPILOT_NAMES.get(autopilot, f"autopilot {autopilot}")
        other = [k for k, (a, _) in MODE_REQUESTS.items() if a == autopilot]
        hint = f": use --request-mode {other[0]}" if other else ""
        raise ValueError(f"--request-mode {request} is {AUTOPILOT_NAMES[want]}'s; the vehicle is {have}{hint}")
    main = PX4_MAIN_MODE_OFFBOARD if request == "offboard" else COPTER_MODE_GUIDED
    return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), 0.0


# -- connection strings ---------------------------------------------------------------------------------------
#: The network forms this sink opens (pymavlink's udp/tcp transports); broadcast and multicast are left out.
NET_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")
CONNECTION_FORMS = ("udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
                    "or a serial device /dev/ttyACM0[,BAUD]")
_HOST_LABEL = re.compile(r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?")
_DEVICE = re.compile(r"^(/dev/[A-Za-z0-9_./-]+)(,([0-9]+))?$")
_WINDOWS_PORT = re.compile(r"^(COM[0-9]+)(,([0-9]+))?$")
#: Names pymavlink opens as a log (by suffix) whatever the path is: never handed to it.
_LOG_SUFFIXES = (".bin", ".px4log", ".log", ".tlog", ".raw", ".mavlink", ".elf", ".csv")


def valid_host(host: str) -> bool:
    """True for a dotted IPv4 address (each part 0-255) or an RFC 1123 host name (``localhost``,
    ``px4.local``). An all-numeric name that is not a valid address (``999.1.1.1``) is refused."""
    parts = host.split(".")
    if all(p.isdigit() for p in parts):
        return len(parts) == 4 and all(len(p) <= 3 and int(p) <= 255 for p in parts)
    return len(host) <= 253 and all(_HOST_LABEL.fullmatch(p) for p in parts)


def _serial_device(conn: str, path: str) -> str:
    """The real path of the serial device ``path`` names, or ValueError saying why it is not one.

    A device is accepted only if, after resolving every symlink and ``..``, it is an existing
    character device under ``/dev`` in folders that only their owner can write (so not ``/dev/shm``
    or ``/dev/mqueue``, where anyone can plant a node), and its name is none that pymavlink would
    open as a log or run as a program (a ``:``, a log suffix, a ``/bin/`` folder)."""
    real = os.path.realpath(path)
    where = f"--mavlink connection {conn!r}"
    if not real.startswith("/dev/") or not _DEVICE.match(real):
        raise ValueError(f"{where} resolves to {real!r}, outside /dev: a serial device must be a /dev node")
    try:
        st = os.stat(real)
    except OSError:
        raise ValueError(f"{where}: no such device {real!r} (is the autopilot plugged in?)") from None
    if not stat.S_ISCHR(st.st_mode):
        raise ValueError(f"{where}: {real!r} is not a character device: a serial port is one (e.g. /dev/ttyACM0)")
    folder = os.path.dirname(real)
    while folder != "/":
        if os.stat(folder).st_mode & (stat.S_IWOTH | stat.S_IWGRP):
            raise ValueError(f"{where}: {real!r} lies in {folder!r}, a folder others can write, so anyone could "
                             f"have planted it: a serial device must be in /dev's own folders")
        folder = os.path.dirname(folder)
    if "/bin/" in real or real.lower().endswith(_LOG_SUFFIXES):
        raise ValueError(f"{where}: {real!r} has a name pymavlink would open as a log or a program")
    return real


def check_connection(conn: str, *, listen_on_any_port: bool = False) -> tuple[str, int | None]:
    """(the device string for ``mavutil.mavlink_connection``, the serial baud rate or None).

    Accepted: ``udpin:HOST:PORT`` (listen), ``udpout:HOST:PORT`` (send to), ``udp:HOST:PORT``
    (listen, pymavlink's older spelling), ``tcp:HOST:PORT`` (connect), ``tcpin:HOST:PORT`` (listen),
    with HOST a dotted IPv4 address or a host name and PORT in 1-65535; a serial device
    (``/dev/ttyACM0``, ``/dev/serial/by-id/...``; ``COM3`` on Windows) with an optional ``,BAUD``
    (default 57600), returned as its real path (see :func:`_serial_device`). Refused: anything else,
    notably a bare ``HOST:PORT`` (the direction would be a guess), broadcast and multicast forms, and
    every name of a regular file: pymavlink replays a file as a log, and *runs* one whose path
    contains ``/bin/``, so nothing that could be a file is ever handed to it. With
    ``listen_on_any_port`` a listening form (``udpin``, ``udp``, ``tcpin``) may name port 0: the
    system picks a free one (the sim vehicle's tests and ``sim serve`` use that).

    Raises:
        ValueError: one line naming the string, what is wrong and the valid forms.
    """
    if not isinstance(conn, str) or not conn.strip():
        raise ValueError(f"--mavlink connection {conn!r} is empty: give {CONNECTION_FORMS}")
    scheme, _, rest = conn.partition(":")
    if scheme in NET_SCHEMES:
        host, _, port = rest.rpartition(":")
        lowest = 0 if listen_on_any_port and scheme in ("udpin", "udp", "tcpin") else 1
        if not host or not port.isdigit() or not lowest <= int(port) <= 65535:
            raise ValueError(f"--mavlink connection {conn!r}: {scheme}: needs HOST:PORT with a port in {lowest}-65535 "
                             f"(e.g. {scheme}:127.0.0.1:14540)")
        if not valid_host(host):
            raise ValueError(f"--mavlink connection {conn!r}: {host!r} is not an IPv4 address (four numbers "
                             f"0-255) or a host name")
        return conn, None
    device = _DEVICE.match(conn) or (_WINDOWS_PORT.match(conn) if os.name == "nt" else None)
    if device is None:
        hint = " (COMn ports are Windows' names; here a serial port is /dev/tty...)" if _WINDOWS_PORT.match(conn) \
            else ""
        raise ValueError(f"--mavlink connection {conn!r} is not one this sink opens{hint}: give {CONNECTION_FORMS}")
    baud = int(device.group(3)) if device.group(3) else 57600
    if baud <= 0:
        raise ValueError(f"--mavlink connection {conn!r}: the baud rate must be positive")
    path = device.group(1)
    return (path if os.name == "nt" else _serial_device(conn, path)), baud


@dataclass(frozen=True)
class MavlinkOptions:
    """The MAVLink sink's settings (``ldvrl-run --sink mavlink`` options).

    Attributes:
        connection: a pymavlink connection string (:func:`check_connection`).
        rate_hz: set-points per second on the wire, every one repeated between decisions (PX4 leaves
            offboard below 2 Hz): 2 < rate_hz <= 50.
        wait_s: how long to wait for the autopilot's first HEARTBEAT (and, with ``request_mode``, for
            its ACK and the mode in its heartbeat).
        heartbeat_timeout_s: no autopilot HEARTBEAT for this long: the link is lost, streaming stops.
        frame_timeout_s: no camera frame for this long: the stream switches to Hover by itself.
        frame_timeout_action: what follows after ``frame_timeout_action_after_s`` more seconds
            without a frame: ``hold`` (keep streaming zero), ``land`` or ``return`` (a COMMAND_LONG).
        frame_timeout_action_after_s: seconds of Hover before that action.
        request_mode: None (never change mode: the default), ``offboard`` (PX4) or ``guided``
            (ArduCopter), requested after one second of streaming.
    """

    connection: str
    rate_hz: float = 20.0
    wait_s: float = 10.0
    heartbeat_timeout_s: float = 3.0
    frame_timeout_s: float = 0.5
    frame_timeout_action: str = "hold"
    frame_timeout_action_after_s: float = 2.0
    request_mode: str | None = None

    def __post_init__(self) -> None:
        check_connection(self.connection)
        r = self.rate_hz
        if not (isinstance(r, (int, float)) and math.isfinite(r) and 2.0 < r <= 50.0):
            raise ValueError(f"--mavlink-rate {r!r} Hz is out of range: PX4 needs more than 2 Hz and the sink "
                             f"sends at most 50 Hz (2 < rate <= 50)")
        for v, flag in ((self.wait_s, "--mavlink-wait"), (self.heartbeat_timeout_s, "--heartbeat-timeout"),
                        (self.frame_timeout_s, "--frame-timeout")):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{flag} must be a positive number of seconds, got {v!r}")
        a = self.frame_timeout_action_after_s
        if not (isinstance(a, (int, float)) and math.isfinite(a) and a >= 0):
            raise ValueError(f"--frame-timeout-action-after must be a number of seconds >= 0, got {a!r}")
        if self.frame_timeout_action not in FRAME_TIMEOUT_ACTIONS:
            raise ValueError(f"unknown --frame-timeout-action {self.frame_timeout_action!r}: choose one of "
                             f"{', '.join(FRAME_TIMEOUT_ACTIONS)}")
        if self.request_mode is not None and self.request_mode not in MODE_REQUESTS:
            raise ValueError(f"unknown --request-mode {self.request_mode!r}: choose one of "
                             f"{', '.join(MODE_REQUESTS)}")

    def describe(self) -> dict[str, Any]:
        return {"connection": self.connection, "rate_hz": self.rate_hz, "wait_s": self.wait_s,
                "heartbeat_timeout_s": self.heartbeat_timeout_s, "frame_timeout_s": self.frame_timeout_s,
                "frame_timeout_action": self.frame_timeout_action,
                "frame_timeout_action_after_s": self.frame_timeout_action_after_s, "request_mode": self.request_mode}
