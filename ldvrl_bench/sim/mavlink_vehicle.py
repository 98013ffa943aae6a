"""The simulator's UAV as a MAVLink vehicle: the autopilot half of the offboard protocol (PX4 flavour).

:class:`SimVehicle` speaks what a PX4 quadrotor says to a companion computer, with pymavlink, so that
``ldvrl-run --sink mavlink`` can be tested end to end over real UDP without an autopilot:

* HEARTBEAT at 1 Hz as system 1 component 1: ``MAV_TYPE_QUADROTOR``, ``MAV_AUTOPILOT_PX4``, armed,
  ``custom_mode`` = PX4's encoding of the current mode (main mode in bits 16-23, sub mode in bits 24-31:
  OFFBOARD = 6 << 16 = 393216; AUTO.LOITER = 4 << 16 | 3 << 24), ``MAV_STATE_ACTIVE``.
* LOCAL_POSITION_NED and ATTITUDE at ``telemetry_hz`` (10-50) from the sim UAV's state. The sim's world
  frame is x, y horizontal, z up, yaw counter-clockwise from +x (``sim/uav.py``); it maps to NED as
  north = x, east = -y, down = -z (the origin is the world's, on the ground), NED yaw = -sim yaw
  (clockwise from north), roll = pitch = 0 (the sim's multirotor is kinematic: it does not tilt).
* SET_POSITION_TARGET_LOCAL_NED in ``MAV_FRAME_BODY_NED`` with the velocity + yaw-rate type mask
  ``0x05C7`` (the sink's contract): vx forward, vy right, vz down, yaw_rate clockwise (= the
  runtime's ``VelocityCommand(forward=vx, right=vy, up=-vz, yaw_right=yaw_rate)``). Any other frame, type
  mask or target is ignored and counted, as an autopilot rejects what it does not support; an ignored
  set-point is no proof of life either.
* Modes (:class:`ModeRules`): it starts in a hold mode (AUTO.LOITER: hover) and enters OFFBOARD only on
  ``MAV_CMD_DO_SET_MODE`` and only once set-points have streamed at > 2 Hz (PX4 user guide, Offboard
  mode: "the vehicle must be already receiving a stream of target setpoints (>2Hz) before this mode can
  be engaged"): gaps under 0.5 s for at least 0.5 s; otherwise it answers
  ``MAV_RESULT_TEMPORARILY_REJECTED``, as PX4's commander does for a denied mode transition. It leaves
  OFFBOARD for the hold mode when no set-point has arrived for ``COM_OF_LOSS_T`` (1 s, PX4's default;
  PX4's offboard check counts the signal as recent while ``now < last + COM_OF_LOSS_T``).
  ``MAV_CMD_NAV_LAND`` / ``MAV_CMD_NAV_RETURN_TO_LAUNCH`` (or DO_SET_MODE to AUTO.LAND / AUTO.RTL) are
  accepted and end the episode (counted). Every command is answered with COMMAND_ACK: accepted (0),
  temporarily rejected (1), denied (2: a mode the sim does not fly, or disarming in flight) or
  unsupported (3: any other command).

The vehicle does not step the simulator itself: :mod:`ldvrl_bench.sim.mavlink_source` asks it for the
set-point answering each decision (:meth:`SimVehicle.wait_answer`), maps it back to an action
(:meth:`SimVehicle.action_for`: the velocity must be one of the action table's commands within 1e-6,
else Hover, counted) and steps the env.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any

from ldvrl_runtime import __version__ as _runtime_version
from ldvrl_runtime.actions import N_ACTIONS, Action, ActionSpeeds, VelocityCommand
from ldvrl_runtime.io import mavlink_wire as wire

#: Tolerance of the set-point -> action-table match (the wire carries float32).
TABLE_TOLERANCE = 1e-6
#: MAV_RESULT numbers by name (common.xml: ACCEPTED 0, TEMPORARILY_REJECTED 1, DENIED 2, UNSUPPORTED 3).
MAV_RESULT = {name: code for code, name in wire.MAV_RESULT_NAMES.items()}
MAV_CMD_COMPONENT_ARM_DISARM = 400
#: Modes in which the vehicle hovers on its own (the "hold" modes), named as ``mavlink_wire.vehicle_mode``.
HOLD_MODES = ("AUTO.LOITER", "POSCTL")
#: Modes whose request ends the episode, with the outcome the episode ends with.
ENDING_MODES = {"AUTO.LAND": "landed", "AUTO.RTL": "returned"}
OFFBOARD = "OFFBOARD"
MAV_FRAME_LOCAL_NED = 1
#: Velocity set-point masks the vehicle follows (bits: 1|2|4 ignore x, y, z; 8|16|32 ignore vx, vy, vz;
#: 64|128|256 ignore afx, afy, afz; 512 force; 1024 ignore yaw; 2048 ignore yaw_rate): velocity + yaw rate
#: (the sink's and MAVSDK's body-frame one), velocity + yaw (MAVSDK's NED one), velocity alone.
VELOCITY_MASKS = {wire.VELOCITY_YAW_RATE_MASK: "yaw_rate", 1 | 2 | 4 | 64 | 128 | 256 | 2048: "yaw",
                  1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048: "none"}
#: The geodetic origin of the local NED frame (the world's origin, on the ground): PX4 SITL's default home
#: (PX4_HOME_LAT, PX4_HOME_LON, PX4_HOME_ALT: Zurich), so tools that draw a map put the vehicle where they
#: would put PX4 SITL's. Local -> geodetic is the flat-earth approximation (WGS-84 equatorial radius).
GEODETIC_ORIGIN = (47.397742, 8.545594, 488.0)
EARTH_RADIUS_M = 6378137.0
#: The limits the vehicle applies to a set-point, named as PX4's parameters (PX4's defaults), read-only.
VELOCITY_LIMITS = {"MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
                   "MC_YAWRATE_MAX": 200.0, "MPC_YAWRAUTO_MAX": 45.0}
#: Gain (1/s) of the yaw controller that turns an absolute NED yaw set-point into a yaw rate.
YAW_GAIN = 1.0
MAV_CMD_GET_HOME_POSITION = 410
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 6, 9
MAV_VTOL_STATE_MC, MAV_LANDED_STATE_IN_AIR = 3, 2
#: AUTOPILOT_VERSION capabilities: COMMAND_INT (8), PARAM_ENCODE_BYTEWISE (16: int32 parameters travel as
#: their bytes in the float field, as PX4 sends them), SET_POSITION_TARGET_LOCAL_NED (128). No missions, no FTP.
AUTOPILOT_CAPABILITIES = 8 | 16 | 128
MSG_IDS = {"HEARTBEAT": 0, "SYS_STATUS": 1, "ATTITUDE": 30, "LOCAL_POSITION_NED": 32, "GLOBAL_POSITION_INT": 33,
           "AUTOPILOT_VERSION": 148, "HOME_POSITION": 242, "EXTENDED_SYS_STATE": 245}


def px4_mode_numbers(mode: str) -> tuple[int, int]:
    """(custom main mode, custom sub mode) of a PX4 mode name ("OFFBOARD" -> (6, 0), "AUTO.LOITER" -> (4, 3)).

    Raises:
        ValueError: a name PX4 does not have (per ``mavlink_wire``'s tables from px4_custom_mode.h).
    """
    main_name, _, sub_name = mode.partition(".")
    mains = {v: k for k, v in wire.PX4_MAIN_MODES.items()}
    subs = {v: k for k, v in wire.PX4_AUTO_SUB_MODES.items()}
    if main_name not in mains or (main_name == "AUTO") != bool(sub_name) or (sub_name and sub_name not in subs):
        raise ValueError(f"{mode!r} is not a PX4 mode (e.g. OFFBOARD, POSCTL, AUTO.LOITER)")
    return mains[main_name], subs[sub_name] if sub_name else 0


def px4_custom_mode(mode: str) -> int:
    """HEARTBEAT ``custom_mode`` of a PX4 mode: main mode in bits 16-23, sub mode in bits 24-31."""
    main, sub = px4_mode_numbers(mode)
    return (main << 16) | (sub << 24)


def px4_base_mode(mode: str) -> int:
    """HEARTBEAT ``base_mode`` of the armed vehicle in ``mode``, as PX4 reports it (pymavlink's ``px4_map``):
    custom mode enabled + armed, and auto | guided | stabilize (29 - 1) for AUTO and OFFBOARD, else
    stabilize | manual input (81 - 1)."""
    main, _ = px4_mode_numbers(mode)
    return wire.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | wire.MAV_MODE_FLAG_SAFETY_ARMED | (28 if main in (4, 6) else 80)


def px4_mode_name(main: int, sub: int) -> str | None:
    """The mode a DO_SET_MODE's (param2, param3) names ("AUTO.x" for main mode 4), or None."""
    name = wire.PX4_MAIN_MODES.get(main)
    if name != "AUTO":
        return name
    sub_name = wire.PX4_AUTO_SUB_MODES.get(sub)
    return None if sub_name is None else f"AUTO.{sub_name}"


def _version_numbers() -> list[int]:
    """The runtime's version as numbers (AUTOPILOT_VERSION's flight_sw_version: this is not PX4's firmware)."""
    return [int(p) for p in _runtime_version.split(".")[:3] if p.isdigit()]


def local_to_geodetic(north: float, east: float, down: float) -> tuple[float, float, float]:
    """(latitude deg, longitude deg, altitude m above mean sea level) of a local NED point (flat earth
    around :data:`GEODETIC_ORIGIN`)."""
    lat0, lon0, alt0 = GEODETIC_ORIGIN
    lat = lat0 + math.degrees(north / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon, alt0 - down


def body_command(setpoint: Setpoint, yaw_ned: float) -> VelocityCommand:
    """The body-frame command a set-point asks for when the vehicle's NED yaw is ``yaw_ned``, within the
    :data:`VELOCITY_LIMITS`. A local-NED velocity is rotated into the body frame; an absolute yaw becomes a
    yaw rate ``YAW_GAIN * (yaw error)`` capped at MPC_YAWRAUTO_MAX."""
    if setpoint.velocity_ned is None:
        fwd, right, up, yaw_right = setpoint.command
    else:
        vn, ve, vd = setpoint.velocity_ned
        c, s = math.cos(yaw_ned), math.sin(yaw_ned)
        fwd, right, up = vn * c + ve * s, -vn * s + ve * c, -vd
        if setpoint.yaw_ned is not None:
            err = math.atan2(math.sin(setpoint.yaw_ned - yaw_ned), math.cos(setpoint.yaw_ned - yaw_ned))
            cap = math.radians(VELOCITY_LIMITS["MPC_YAWRAUTO_MAX"])
            yaw_right = max(-cap, min(cap, YAW_GAIN * err))
        else:
            yaw_right = setpoint.command.yaw_right
    xy = math.hypot(fwd, right)
    if xy > VELOCITY_LIMITS["MPC_XY_VEL_MAX"]:
        fwd, right = (v * VELOCITY_LIMITS["MPC_XY_VEL_MAX"] / xy for v in (fwd, right))
    up = max(-VELOCITY_LIMITS["MPC_Z_VEL_MAX_DN"], min(VELOCITY_LIMITS["MPC_Z_VEL_MAX_UP"], up))
    rate_cap = math.radians(VELOCITY_LIMITS["MC_YAWRATE_MAX"])
    return VelocityCommand(fwd, right, up, max(-rate_cap, min(rate_cap, yaw_right)))


def command_to_action(command: VelocityCommand, speeds: ActionSpeeds) -> int | None:
    """The action whose command equals ``command`` within :data:`TABLE_TOLERANCE` per axis, or None."""
    for a in range(N_ACTIONS):
        if all(abs(x - y) <= TABLE_TOLERANCE for x, y in zip(command, speeds.command(a), strict=True)):
            return a
    return None


def vehicle_endpoint(sink_connection: str) -> str:
    """The connection string on which the vehicle answers a sink that uses ``sink_connection``.

    ``udpout:H:P`` (the sink sends to P) -> ``udpin:H:P`` (the vehicle listens there); ``udpin:H:P`` or
    ``udp:H:P`` (the sink listens) -> ``udpout:H:P`` (127.0.0.1 for a wildcard host); ``tcp:H:P`` ->
    ``tcpin:H:P`` and back.

    Raises:
        ValueError: a serial device or anything else that is not UDP/TCP host:port.
    """
    scheme, _, rest = sink_connection.partition(":")
    host, _, port = rest.rpartition(":")
    pairs = {"udpout": "udpin", "udpin": "udpout", "udp": "udpout", "tcp": "tcpin", "tcpin": "tcp"}
    if scheme not in pairs or not host or not port.isdigit():
        raise ValueError(f"the sim vehicle answers a UDP or TCP link (udpout:HOST:PORT, udpin:HOST:PORT, "
                         f"tcp:HOST:PORT, tcpin:HOST:PORT); got {sink_connection!r}")
    other = pairs[scheme]
    if other in ("udpout", "tcp") and host == "0.0.0.0":
        host = "127.0.0.1"
    return f"{other}:{host}:{port}"


class ModeRules:
    """The autopilot's mode logic, on an explicit clock (seconds; :class:`SimVehicle` passes its monotonic one).

    PX4's rule, from its source rather than the user guide's sentence: commander grants OFFBOARD when the
    mode's requirement holds, and the offboard check (``HealthAndArmingChecks/checks/offboardCheck.cpp``)
    sets that requirement as "a set-point arrived less than ``COM_OF_LOSS_T`` ago" (``now < last +
    COM_OF_LOSS_T``, the velocity estimate valid); it does not measure a rate. So one set-point, then the
    request (MAVSDK's offboard example) is granted; a request with no recent set-point is answered
    ``TEMPORARILY_REJECTED``, as commander answers a denied transition. The same test, failing while in
    OFFBOARD, is the offboard-loss failsafe: back to the hold mode (``COM_OBL_RC_ACT`` = Hold).

    Args:
        hold_mode: the mode it starts in and falls back to ("AUTO.LOITER" or "POSCTL").
        start_in_offboard: start in OFFBOARD (demos and tests that do not exercise mode changes; the
            offboard-loss rule applies from the first set-point on).
        loss_s: ``COM_OF_LOSS_T`` (PX4's default 1 s): a set-point counts as recent for this long.
    """

    def __init__(self, *, hold_mode: str = "AUTO.LOITER", start_in_offboard: bool = False,
                 loss_s: float = 1.0) -> None:
        if hold_mode not in HOLD_MODES:
            raise ValueError(f"hold_mode must be one of {HOLD_MODES}, got {hold_mode!r}")
        if not (isinstance(loss_s, (int, float)) and math.isfinite(loss_s) and loss_s > 0):
            raise ValueError(f"ModeRules.loss_s must be a positive number, got {loss_s!r}")
        self.hold_mode, self.loss_s = hold_mode, float(loss_s)
        self.mode = OFFBOARD if start_in_offboard else hold_mode
        self._last_setpoint_s: float | None = None
        self.counts = {"offboard_entered": 0, "offboard_rejected": 0, "offboard_lost": 0, "mode_denied": 0}

    def setpoint(self, now: float) -> None:
        """An accepted set-point arrived at ``now``."""
        self._last_setpoint_s = now

    def signal_recent(self, now: float) -> bool:
        """PX4's offboard check: a set-point arrived and ``now < last + COM_OF_LOSS_T``."""
        return self._last_setpoint_s is not None and now < self._last_setpoint_s + self.loss_s

    def update(self, now: float) -> bool:
        """Apply the offboard-loss rule at ``now``; True when it changed the mode."""
        # a vehicle started in OFFBOARD has no stream to lose until its first set-point
        if self.mode == OFFBOARD and self._last_setpoint_s is not None and not self.signal_recent(now):
            self.mode = self.hold_mode
            self.counts["offboard_lost"] += 1
            return True
        return False

    def request(self, mode: str | None, now: float) -> int:
        """A DO_SET_MODE to ``mode`` (None: numbers that name no PX4 mode) -> the MAV_RESULT of its ack."""
        self.update(now)
        if mode == OFFBOARD:
            if not self.signal_recent(now):
                self.counts["offboard_rejected"] += 1
                return MAV_RESULT["TEMPORARILY_REJECTED"]
            if self.mode != OFFBOARD:
                self.counts["offboard_entered"] += 1
            self.mode = OFFBOARD
            return MAV_RESULT["ACCEPTED"]
        if mode in HOLD_MODES or mode in ENDING_MODES:
            self.mode = mode
            return MAV_RESULT["ACCEPTED"]
        self.counts["mode_denied"] += 1
        return MAV_RESULT["DENIED"]

    def back_to_hold(self) -> None:
        """After a landing or a return: the next flight starts in the hold mode again."""
        self.mode = self.hold_mode


@dataclass(frozen=True)
class VehicleConfig:
    """How the sim vehicle behaves on the link.

    Attributes:
        system_id: MAVLink system id of the vehicle (the sink learns it from the heartbeat).
        component_id: its component id (1 = MAV_COMP_ID_AUTOPILOT1).
        telemetry_hz: LOCAL_POSITION_NED and ATTITUDE rate (10-50 Hz).
        heartbeat_hz: HEARTBEAT rate (1 Hz, as PX4).
        hold_mode: "AUTO.LOITER" or "POSCTL": where it starts and falls back to.
        start_in_offboard: start in OFFBOARD (demos and tests that do not exercise mode changes).
        offboard_loss_s: COM_OF_LOSS_T: a set-point is recent for this long; OFFBOARD needs a recent one and
            is left for the hold mode without one (:class:`ModeRules`).
    """

    system_id: int = 1
    component_id: int = wire.MAV_COMP_ID_AUTOPILOT1
    telemetry_hz: float = 20.0
    heartbeat_hz: float = 1.0
    hold_mode: str = "AUTO.LOITER"
    start_in_offboard: bool = False
    offboard_loss_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("system_id", "component_id"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 255:
                raise ValueError(f"VehicleConfig.{name} must be an integer in [1, 255], got {v!r}")
        if not 10.0 <= self.telemetry_hz <= 50.0:
            raise ValueError(f"VehicleConfig.telemetry_hz must be in [10, 50], got {self.telemetry_hz!r}")
        if not (math.isfinite(self.heartbeat_hz) and self.heartbeat_hz > 0):
            raise ValueError(f"VehicleConfig.heartbeat_hz must be positive, got {self.heartbeat_hz!r}")
        self.rules()  # the mode fields' checks

    def rules(self) -> ModeRules:
        return ModeRules(hold_mode=self.hold_mode, start_in_offboard=self.start_in_offboard,
                         loss_s=self.offboard_loss_s)


@dataclass(frozen=True)
class Setpoint:
    """One accepted set-point that differed from the one before it (a new decision, or a failsafe).

    Attributes:
        serial: 1, 2, ... in order of arrival (repeats of the same decision keep their first serial).
        time_boot_ms: the decision time it carries (the source's clock, ms).
        command: its velocity, as the runtime's command (body frame; for a local-NED set-point, its
            yaw rate alone, the velocity being in ``velocity_ned``).
        received_s: ``time.perf_counter()`` when the vehicle first received it.
        velocity_ned: a ``MAV_FRAME_LOCAL_NED`` set-point's (north, east, down) velocity; None in the body frame.
        yaw_ned: an absolute NED yaw (rad) the set-point asks for, or None (a yaw rate, or no yaw).
    """

    serial: int
    time_boot_ms: int
    command: VelocityCommand
    received_s: float
    velocity_ned: tuple[float, float, float] | None = None
    yaw_ned: float | None = None


#: Counters of :attr:`SimVehicle.counts` (besides :attr:`ModeRules.counts`).
VEHICLE_COUNTS = ("setpoints", "setpoints_local_ned", "params_sent", "params_set", "decisions",
                  "ignored_frame", "ignored_mask", "ignored_target", "off_table",
                  "hold_steps", "offboard_steps", "commands", "unsupported_commands", "land", "return",
                  "heartbeats_sent", "telemetry_sent", "peer_heartbeats")


class SimVehicle:
    """The autopilot side of the link, on its own I/O thread (module docstring).

    Args:
        connection: pymavlink connection string the vehicle opens (e.g. ``udpin:127.0.0.1:14540``; port 0
            picks a free port: see :attr:`port`).
        speeds: the env's action speeds: the table set-points are mapped back to.
        config: link behaviour (defaults: PX4-like).

    Raises:
        ValueError: the connection cannot be opened (the message names it).
    """

    def __init__(self, connection: str, speeds: ActionSpeeds, config: VehicleConfig | None = None) -> None:
        try:
            from pymavlink import mavutil
        except ImportError:
            raise ValueError("the sim vehicle needs pymavlink, which is not installed: "
                             "pip install 'ldvrl-bench[mavlink]'") from None

        self.config = cfg = config or VehicleConfig()
        self.connection_string = connection
        self.speeds = speeds
        # never a file pymavlink would replay or run
        device, baud = wire.check_connection(connection, listen_on_any_port=True)
        try:
            self._conn = mavutil.mavlink_connection(device, baud=baud or 57600, source_system=cfg.system_id,
                                                    source_component=cfg.component_id)
        except (OSError, ValueError) as exc:
            raise ValueError(f"the sim vehicle cannot open {connection!r}: {exc}") from None
        self._mav_type, self._mav_state = mavutil.mavlink.MAV_TYPE_QUADROTOR, wire.MAV_STATE_ACTIVE
        self.rules = cfg.rules()
        self.counts = dict.fromkeys(VEHICLE_COUNTS, 0)
        self._t0 = time.monotonic()
        self.mode_log: list[tuple[float, str]] = [(0.0, self.rules.mode)]
        self._cv = threading.Condition()
        self._decisions: deque[Setpoint] = deque(maxlen=256)
        self._last_value: tuple[Any, ...] | None = None
        self._latest: Setpoint | None = None
        self._end_request: str | None = None
        self._beat_now = False
        self._state = (0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)  # ms, NED pos, NED vel, yaw, yaw rate
        #: (command, MAV_RESULT) of every command answered, in order (what a client asked and was told).
        self.command_log: list[tuple[int, int]] = []
        ids = MSG_IDS
        self._senders = {ids["HEARTBEAT"]: self._send_heartbeat, ids["SYS_STATUS"]: self._send_sys_status,
                         ids["ATTITUDE"]: self._send_attitude, ids["LOCAL_POSITION_NED"]: self._send_local_position,
                         ids["GLOBAL_POSITION_INT"]: self._send_global_position,
                         ids["AUTOPILOT_VERSION"]: self._send_autopilot_version,
                         ids["HOME_POSITION"]: self._send_home_position,
                         ids["EXTENDED_SYS_STATE"]: self._send_extended_sys_state}
        tel = 1.0 / cfg.telemetry_hz
        # what streams unasked, and how often (s); MAV_CMD_SET_MESSAGE_INTERVAL changes it per message
        self._default_periods: dict[int, float | None] = {
            ids["LOCAL_POSITION_NED"]: tel, ids["ATTITUDE"]: tel, ids["GLOBAL_POSITION_INT"]: tel,
            ids["SYS_STATUS"]: 1.0, ids["EXTENDED_SYS_STATE"]: 1.0, ids["HOME_POSITION"]: 2.0}
        self._periods = dict(self._default_periods)
        self._next_send = dict.fromkeys(self._senders, time.monotonic())
        self._requested: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-vehicle", daemon=True)
        self._thread.start()

    # -- what the source asks ---------------------------------------------------------------------------
    @property
    def port(self) -> int | None:
        """The local port of a UDP link (the free port picked for ``:0``)."""
        sock: Any = getattr(self._conn, "port", None)
        try:
            return int(sock.getsockname()[1]) if hasattr(sock, "getsockname") else None
        except OSError:
            return None

    @property
    def mode(self) -> str:
        with self._cv:
            self._update_mode(time.monotonic())
            return self.rules.mode

    def mark(self) -> int:
        """The serial of the newest set-point so far: :meth:`wait_answer` looks only at later ones."""
        with self._cv:
            return self._decisions[-1].serial if self._decisions else 0

    def wait_answer(self, time_ms: int, after: int, timeout_s: float) -> Setpoint | None:
        """The first set-point after serial ``after`` that carries a decision time >= ``time_ms`` (None after
        ``timeout_s``). A set-point already streaming before the mark (a repeat, or a failsafe Hover stamped
        ahead of the frames) never answers frames handed over after it."""
        def found() -> Setpoint | None:
            return next((d for d in self._decisions if d.serial > after and d.time_boot_ms >= time_ms), None)

        with self._cv:
            self._cv.wait_for(lambda: found() is not None, timeout_s)
            return found()

    def latest(self) -> Setpoint | None:
        """The newest set-point received (realtime stepping flies it)."""
        with self._cv:
            return self._latest

    def wait_mode(self, mode: str, timeout_s: float) -> bool:
        """Wait until the vehicle is in ``mode`` (a pilot switching it); False after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                self._update_mode(time.monotonic())
                if self.rules.mode == mode:
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(min(left, 0.05))

    def action_for(self, setpoint: Setpoint | None) -> tuple[int, str]:
        """(the action the vehicle flies for ``setpoint``, why): "offboard" (its table action), "hold_mode"
        (not in OFFBOARD: hover), "off_table" (a velocity outside the table: hover) or "no_setpoint"."""
        hover = int(Action.HOVER)
        if self.mode != OFFBOARD:
            self.counts["hold_steps"] += 1
            return hover, "hold_mode"
        if setpoint is None:
            return hover, "no_setpoint"
        action = None if setpoint.velocity_ned is not None else command_to_action(setpoint.command, self.speeds)
        if action is None:
            self.counts["off_table"] += 1
            return hover, "off_table"
        self.counts["offboard_steps"] += 1
        return action, "offboard"

    def command_for(self, setpoint: Setpoint | None) -> tuple[VelocityCommand, str]:
        """(the command the vehicle flies for ``setpoint``, why), any velocity (``sim serve``): "offboard"
        (:func:`body_command` at the current yaw; one that equals an action-table command within
        :data:`TABLE_TOLERANCE` flies that command exactly, as the wire is float32), "hold_mode" or
        "no_setpoint" (zero velocity: the hold modes hover)."""
        hover = self.speeds.command(int(Action.HOVER))
        if self.mode != OFFBOARD:
            self.counts["hold_steps"] += 1
            return hover, "hold_mode"
        if setpoint is None:
            return hover, "no_setpoint"
        with self._cv:
            yaw_ned = self._state[3]
        command = body_command(setpoint, yaw_ned)
        action = command_to_action(command, self.speeds)
        self.counts["offboard_steps"] += 1
        return (command if action is None else self.speeds.command(action)), "offboard"

    def take_end_request(self) -> str | None:
        """"landed" / "returned" once after a land or return-to-launch request (the mode goes back to hold)."""
        with self._cv:
            end, self._end_request = self._end_request, None
            if end is not None:
                self.rules.back_to_hold()
                self._mode_changed()
            return end

    def publish_state(self, time_s: float, position: Any, yaw: float, velocity: Any, yaw_rate: float) -> None:
        """The sim UAV's state (sim frame: x, y, z up; yaw counter-clockwise) for the telemetry, in NED."""
        x, y, z = (float(v) for v in position)
        vx, vy, vz = (float(v) for v in velocity)
        yaw_ned = math.atan2(math.sin(-yaw), math.cos(-yaw))
        with self._cv:
            self._state = (wire.time_boot_ms(time_s), (x, -y, -z), (vx, -vy, -vz), yaw_ned, -float(yaw_rate))

    def describe(self) -> dict[str, Any]:
        with self._cv:
            answered: dict[str, int] = {}
            by_id: dict[str, dict[str, int]] = {}
            for cmd, result in self.command_log:
                name = wire.MAV_RESULT_NAMES.get(result, str(result))
                answered[name] = answered.get(name, 0) + 1
                by_id.setdefault(str(cmd), {}).setdefault(name, 0)
                by_id[str(cmd)][name] += 1
            unsupported = sorted({c for c, r in self.command_log if r == MAV_RESULT["UNSUPPORTED"]})
            return {"connection": self.connection_string, "config": asdict(self.config), "mode": self.rules.mode,
                    "counts": {**self.counts, **self.rules.counts}, "commands_answered": answered,
                    "commands_by_id": by_id,
                    "unsupported_command_ids": unsupported,
                    "mode_log": [{"t_s": round(t, 3), "mode": m} for t, m in self.mode_log]}

    def close(self) -> None:
        """Stop the I/O thread and close the link (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._conn.close()

    def __enter__(self) -> SimVehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the I/O thread ---------------------------------------------------------------------------------
    def _update_mode(self, now: float) -> None:  # under self._cv
        if self.rules.update(now):
            self._mode_changed()

    def _mode_changed(self) -> None:  # under self._cv: log it, and say it in a heartbeat at once
        self.mode_log.append((time.monotonic() - self._t0, self.rules.mode))
        self._beat_now = True

    def _run(self) -> None:
        hb_period = 1.0 / self.config.heartbeat_hz
        next_hb = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            with self._cv:
                self._update_mode(now)
                beat_now, self._beat_now = self._beat_now, False
            if now >= next_hb or beat_now:
                self._send_heartbeat()
                next_hb = now + hb_period
            for msg_id, period in list(self._periods.items()):
                if period is not None and now >= self._next_send[msg_id]:
                    self._senders[msg_id]()
                    self._next_send[msg_id] = now + period
            due = [t for m, t in self._next_send.items() if self._periods.get(m) is not None]
            wake = min([next_hb, now + 0.05, *due])
            msg = self._conn.recv_match(blocking=True, timeout=max(0.001, wake - now))
            if msg is not None:
                self._handle(msg)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_setpoint(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg)
        elif kind == "HEARTBEAT":
            self.counts["peer_heartbeats"] += 1
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self._on_param(msg)

    def _for_me(self, msg: Any) -> bool:
        return msg.target_system in (0, self.config.system_id) and \
            msg.target_component in (0, self.config.component_id)

    def _on_setpoint(self, msg: Any) -> None:
        received = time.perf_counter()
        if not self._for_me(msg):
            self.counts["ignored_target"] += 1
            return
        if msg.coordinate_frame not in (wire.MAV_FRAME_BODY_NED, MAV_FRAME_LOCAL_NED):
            self.counts["ignored_frame"] += 1
            return
        yaw_use = VELOCITY_MASKS.get(int(msg.type_mask))
        used = [msg.vx, msg.vy, msg.vz] + ([msg.yaw_rate] if yaw_use == "yaw_rate" else []) + \
            ([msg.yaw] if yaw_use == "yaw" else [])
        if yaw_use is None or not all(math.isfinite(v) for v in used):
            self.counts["ignored_mask"] += 1
            return
        rate = float(msg.yaw_rate) if yaw_use == "yaw_rate" else 0.0
        yaw = float(msg.yaw) if yaw_use == "yaw" else None
        if msg.coordinate_frame == wire.MAV_FRAME_BODY_NED and yaw is None:
            command, ned = wire.command_from_fields(msg.vx, msg.vy, msg.vz, rate), None
        elif msg.coordinate_frame == wire.MAV_FRAME_BODY_NED:  # a body velocity with an absolute yaw: not PX4's
            self.counts["ignored_mask"] += 1
            return
        else:
            command, ned = VelocityCommand(0.0, 0.0, 0.0, rate), (float(msg.vx), float(msg.vy), float(msg.vz))
        value = (int(msg.time_boot_ms), command, ned, yaw)
        with self._cv:
            self.counts["setpoints"] += 1
            if ned is not None:
                self.counts["setpoints_local_ned"] += 1
            self.rules.setpoint(time.monotonic())
            if value != self._last_value:
                self._last_value = value
                self.counts["decisions"] += 1
                serial = self._decisions[-1].serial + 1 if self._decisions else 1
                self._decisions.append(Setpoint(serial, value[0], command, received, ned, yaw))
            self._latest = self._decisions[-1]
            self._cv.notify_all()

    def _on_command(self, msg: Any) -> None:
        if not self._for_me(msg):
            return
        self.counts["commands"] += 1
        cmd = int(msg.command)
        with self._cv:
            if cmd == wire.MAV_CMD_DO_SET_MODE:
                custom = int(msg.param1) & wire.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                mode = px4_mode_name(int(msg.param2), int(msg.param3)) if custom else None
                before = self.rules.mode
                result = self.rules.request(mode, time.monotonic())
                if result == MAV_RESULT["ACCEPTED"] and mode in ENDING_MODES:
                    self._end(ENDING_MODES[mode])
                if self.rules.mode != before:
                    self._mode_changed()
            elif cmd in (wire.MAV_CMD_NAV_LAND, wire.MAV_CMD_NAV_RETURN_TO_LAUNCH):
                self.rules.mode = "AUTO.LAND" if cmd == wire.MAV_CMD_NAV_LAND else "AUTO.RTL"
                self._mode_changed()
                self._end(ENDING_MODES[self.rules.mode])
                result = MAV_RESULT["ACCEPTED"]
            elif cmd == MAV_CMD_COMPONENT_ARM_DISARM:  # it flies armed; disarming in flight is refused
                result = MAV_RESULT["ACCEPTED"] if round(float(msg.param1)) == 1 else MAV_RESULT["DENIED"]
            elif cmd in (MAV_CMD_REQUEST_MESSAGE, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, MAV_CMD_GET_HOME_POSITION):
                wanted = {MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: MSG_IDS["AUTOPILOT_VERSION"],
                          MAV_CMD_GET_HOME_POSITION: MSG_IDS["HOME_POSITION"]}.get(cmd, round(float(msg.param1)))
                result = MAV_RESULT["ACCEPTED"] if wanted in self._senders else MAV_RESULT["DENIED"]
                if result == MAV_RESULT["ACCEPTED"]:
                    self._requested.append(wanted)
            elif cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
                result = self._set_interval(round(float(msg.param1)), float(msg.param2))
            else:
                self.counts["unsupported_commands"] += 1
                result = MAV_RESULT["UNSUPPORTED"]
            self.command_log.append((cmd, result))
            self._cv.notify_all()
        self._conn.mav.command_ack_send(cmd, result)
        while self._requested:  # after the ack, as PX4 does
            self._senders[self._requested.pop(0)]()

    def _set_interval(self, msg_id: int, interval_us: float) -> int:  # under self._cv
        """MAV_CMD_SET_MESSAGE_INTERVAL: a streamed message's period (-1: stop, 0: its default)."""
        if msg_id not in self._senders or msg_id == MSG_IDS["HEARTBEAT"] or not math.isfinite(interval_us):
            return MAV_RESULT["DENIED"]
        if interval_us == -1:
            self._periods[msg_id] = None
        elif interval_us == 0:
            self._periods[msg_id] = self._default_periods.get(msg_id)
        elif interval_us > 0:
            self._periods[msg_id] = max(interval_us * 1e-6, 1.0 / 50.0)
        else:
            return MAV_RESULT["DENIED"]
        self._next_send[msg_id] = time.monotonic()
        return MAV_RESULT["ACCEPTED"]

    # -- parameters -------------------------------------------------------------------------------------
    def _param_table(self) -> list[tuple[str, float | int]]:
        """The parameters, each one what the vehicle does (PX4's names and types: float or int32)."""
        return [("COM_OF_LOSS_T", float(self.rules.loss_s)),
                ("COM_OBL_RC_ACT", 5 if self.rules.hold_mode == "AUTO.LOITER" else 0),  # 5 Hold, 0 Position
                ("MAV_SYS_ID", int(self.config.system_id)), ("MAV_TYPE", int(self._mav_type)),
                *((name, float(v)) for name, v in VELOCITY_LIMITS.items())]

    def _send_param(self, index: int) -> None:
        table = self._param_table()
        name, value = table[index]
        if isinstance(value, int):  # PX4 sends int32 bytewise in the float field (PARAM_ENCODE_BYTEWISE)
            wire_value, kind = struct.unpack("<f", struct.pack("<i", value))[0], MAV_PARAM_TYPE_INT32
        else:
            wire_value, kind = value, MAV_PARAM_TYPE_REAL32
        self._conn.mav.param_value_send(name.encode(), wire_value, kind, len(table), index)
        self.counts["params_sent"] += 1

    def _on_param(self, msg: Any) -> None:
        if not self._for_me(msg):
            return
        names = [n for n, _ in self._param_table()]
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for i in range(len(names)):
                self._send_param(i)
            return
        pid = msg.param_id.decode(errors="replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
        pid = pid.rstrip("\x00")
        if kind == "PARAM_REQUEST_READ":
            index = int(msg.param_index) if int(msg.param_index) >= 0 else (names.index(pid) if pid in names else -1)
            if 0 <= index < len(names):
                self._send_param(index)
            return
        if pid not in names:  # PARAM_SET of a parameter it does not have: PX4 stays silent too
            return
        # only COM_OF_LOSS_T changes what the vehicle does; the others are read-only (the value is echoed)
        value = float(msg.param_value)
        if pid == "COM_OF_LOSS_T" and math.isfinite(value) and 0 < value <= 60:
            with self._cv:
                self.rules.loss_s = value
            self.counts["params_set"] += 1
        self._send_param(names.index(pid))

    def _end(self, outcome: str) -> None:  # under self._cv
        self.counts["land" if outcome == "landed" else "return"] += 1
        self._end_request = outcome

    def _send_heartbeat(self) -> None:
        with self._cv:
            mode = self.rules.mode
        self._conn.mav.heartbeat_send(self._mav_type, wire.MAV_AUTOPILOT_PX4, px4_base_mode(mode),
                                      px4_custom_mode(mode), self._mav_state)
        self.counts["heartbeats_sent"] += 1

    def _send_local_position(self) -> None:
        with self._cv:
            ms, (x, y, z), (vx, vy, vz), _, _ = self._state
        self._conn.mav.local_position_ned_send(ms, x, y, z, vx, vy, vz)
        self.counts["telemetry_sent"] += 1

    def _send_attitude(self) -> None:
        with self._cv:
            ms, _, _, yaw, yaw_rate = self._state
        self._conn.mav.attitude_send(ms, 0.0, 0.0, yaw, 0.0, 0.0, yaw_rate)

    def _send_global_position(self) -> None:
        with self._cv:
            ms, (x, y, z), (vx, vy, vz), yaw, _ = self._state
        lat, lon, alt = local_to_geodetic(x, y, z)
        hdg = round(math.degrees(yaw) * 100.0) % 36000
        self._conn.mav.global_position_int_send(ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0),
                                                round(-z * 1000.0), round(vx * 100), round(vy * 100),
                                                round(vz * 100), hdg)

    def _send_sys_status(self) -> None:
        # the kinematic model's ground truth stands in for gyro, accelerometer, compass, barometer and GPS: all
        # present, enabled, healthy; the battery is not modelled (voltage UINT16_MAX, current -1, remaining -1)
        sensors = 1 | 2 | 4 | 8 | 32
        self._conn.mav.sys_status_send(sensors, sensors, sensors, 0, 65535, -1, -1, 0, 0, 0, 0, 0, 0)

    def _send_extended_sys_state(self) -> None:
        self._conn.mav.extended_sys_state_send(MAV_VTOL_STATE_MC, MAV_LANDED_STATE_IN_AIR)

    def _send_home_position(self) -> None:
        lat, lon, alt = GEODETIC_ORIGIN
        self._conn.mav.home_position_send(round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0), 0.0, 0.0, 0.0,
                                          [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)

    def _send_autopilot_version(self) -> None:
        major, minor, patch = (int(p) for p in (_version_numbers() + [0, 0, 0])[:3])
        version = (major << 24) | (minor << 16) | (patch << 8)  # FIRMWARE_VERSION_TYPE_DEV (0): not PX4's
        self._conn.mav.autopilot_version_send(AUTOPILOT_CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                              0, 0, 0x4C44_5652_4C00_0000 | self.config.system_id)
