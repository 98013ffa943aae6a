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
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any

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

    Args:
        hold_mode: the mode it starts in and falls back to ("AUTO.LOITER" or "POSCTL").
        start_in_offboard: start in OFFBOARD (demos and tests that do not exercise mode changes; the
            offboard-loss rule applies from the first set-point on).
        min_rate_hz: the stream counts as live while set-points are less than ``1 / min_rate_hz`` apart
            (PX4: > 2 Hz).
        warmup_s: how long the stream must have been live before OFFBOARD is accepted (0.5 s: one period of
            a 2 Hz stream, the least that shows a rate above 2 Hz; the PX4 guide says "more than a second",
            PX4's offboard check itself only asks for a recent set-point).
        loss_s: OFFBOARD is left when no set-point arrived for this long (PX4's COM_OF_LOSS_T, 1 s).
    """

    def __init__(self, *, hold_mode: str = "AUTO.LOITER", start_in_offboard: bool = False,
                 min_rate_hz: float = 2.0, warmup_s: float = 0.5, loss_s: float = 1.0) -> None:
        if hold_mode not in HOLD_MODES:
            raise ValueError(f"hold_mode must be one of {HOLD_MODES}, got {hold_mode!r}")
        for name, v in (("min_rate_hz", min_rate_hz), ("warmup_s", warmup_s), ("loss_s", loss_s)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"ModeRules.{name} must be a positive number, got {v!r}")
        self.hold_mode, self.min_rate_hz, self.warmup_s, self.loss_s = hold_mode, min_rate_hz, warmup_s, loss_s
        self.mode = OFFBOARD if start_in_offboard else hold_mode
        self._last_setpoint_s: float | None = None
        self._live_since_s: float | None = None  # first set-point of the current run of < 1/min_rate gaps
        self.counts = {"offboard_entered": 0, "offboard_rejected": 0, "offboard_lost": 0, "mode_denied": 0}

    def setpoint(self, now: float) -> None:
        """An accepted set-point arrived at ``now``."""
        if self._last_setpoint_s is None or now - self._last_setpoint_s >= 1.0 / self.min_rate_hz:
            self._live_since_s = now  # a gap of 1/min_rate or more breaks the run: it starts again here
        self._last_setpoint_s = now

    def live_for(self, now: float) -> float | None:
        """How long the stream has been live at ``now`` (None: it is not: no set-point within 1/min_rate)."""
        if self._last_setpoint_s is None or self._live_since_s is None or \
                now - self._last_setpoint_s >= 1.0 / self.min_rate_hz:
            return None
        return now - self._live_since_s

    def update(self, now: float) -> bool:
        """Apply the offboard-loss rule at ``now``; True when it changed the mode."""
        # a vehicle started in OFFBOARD has no stream to lose until its first set-point
        if self.mode == OFFBOARD and self._last_setpoint_s is not None and now - self._last_setpoint_s >= self.loss_s:
            self.mode = self.hold_mode
            self.counts["offboard_lost"] += 1
            return True
        return False

    def request(self, mode: str | None, now: float) -> int:
        """A DO_SET_MODE to ``mode`` (None: numbers that name no PX4 mode) -> the MAV_RESULT of its ack."""
        self.update(now)
        if mode == OFFBOARD:
            live = self.live_for(now)
            if live is None or live < self.warmup_s:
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
        min_rate_hz: the set-point stream must be faster than this (PX4: 2 Hz).
        offboard_warmup_s: live-stream time required before OFFBOARD is accepted (:class:`ModeRules`).
        offboard_loss_s: COM_OF_LOSS_T: no set-point this long -> leave OFFBOARD for the hold mode.
    """

    system_id: int = 1
    component_id: int = wire.MAV_COMP_ID_AUTOPILOT1
    telemetry_hz: float = 20.0
    heartbeat_hz: float = 1.0
    hold_mode: str = "AUTO.LOITER"
    start_in_offboard: bool = False
    min_rate_hz: float = 2.0
    offboard_warmup_s: float = 0.5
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
                         min_rate_hz=self.min_rate_hz, warmup_s=self.offboard_warmup_s, loss_s=self.offboard_loss_s)


@dataclass(frozen=True)
class Setpoint:
    """One accepted set-point that differed from the one before it (a new decision, or a failsafe).

    Attributes:
        serial: 1, 2, ... in order of arrival (repeats of the same decision keep their first serial).
        time_boot_ms: the decision time it carries (the source's clock, ms).
        command: its velocity, as the runtime's command.
        received_s: ``time.perf_counter()`` when the vehicle first received it.
    """

    serial: int
    time_boot_ms: int
    command: VelocityCommand
    received_s: float


#: Counters of :attr:`SimVehicle.counts` (besides :attr:`ModeRules.counts`).
VEHICLE_COUNTS = ("setpoints", "decisions", "ignored_frame", "ignored_mask", "ignored_target", "off_table",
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
        self._last_value: tuple[int, VelocityCommand] | None = None
        self._latest: Setpoint | None = None
        self._end_request: str | None = None
        self._beat_now = False
        self._state = (0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)  # ms, NED pos, NED vel, yaw, yaw rate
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
        action = command_to_action(setpoint.command, self.speeds)
        if action is None:
            self.counts["off_table"] += 1
            return hover, "off_table"
        self.counts["offboard_steps"] += 1
        return action, "offboard"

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
            return {"connection": self.connection_string, "config": asdict(self.config), "mode": self.rules.mode,
                    "counts": {**self.counts, **self.rules.counts},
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
        cfg = self.config
        hb_period, tel_period = 1.0 / cfg.heartbeat_hz, 1.0 / cfg.telemetry_hz
        next_hb = next_tel = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            with self._cv:
                self._update_mode(now)
                beat_now, self._beat_now = self._beat_now, False
            if now >= next_hb or beat_now:
                self._send_heartbeat()
                next_hb = now + hb_period
            if now >= next_tel:
                self._send_telemetry()
                next_tel = now + tel_period
            msg = self._conn.recv_match(blocking=True, timeout=max(0.001, min(next_hb, next_tel, now + 0.05) - now))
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

    def _for_me(self, msg: Any) -> bool:
        return msg.target_system in (0, self.config.system_id) and \
            msg.target_component in (0, self.config.component_id)

    def _on_setpoint(self, msg: Any) -> None:
        received = time.perf_counter()
        if not self._for_me(msg):
            self.counts["ignored_target"] += 1
            return
        if msg.coordinate_frame != wire.MAV_FRAME_BODY_NED:
            self.counts["ignored_frame"] += 1
            return
        if msg.type_mask != wire.VELOCITY_YAW_RATE_MASK:
            self.counts["ignored_mask"] += 1
            return
        value = (int(msg.time_boot_ms), wire.command_from_fields(msg.vx, msg.vy, msg.vz, msg.yaw_rate))
        with self._cv:
            self.counts["setpoints"] += 1
            self.rules.setpoint(time.monotonic())
            if value != self._last_value:
                self._last_value = value
                self.counts["decisions"] += 1
                serial = self._decisions[-1].serial + 1 if self._decisions else 1
                self._decisions.append(Setpoint(serial, value[0], value[1], received))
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
            else:
                self.counts["unsupported_commands"] += 1
                result = MAV_RESULT["UNSUPPORTED"]
            self._cv.notify_all()
        self._conn.mav.command_ack_send(cmd, result)

    def _end(self, outcome: str) -> None:  # under self._cv
        self.counts["land" if outcome == "landed" else "return"] += 1
        self._end_request = outcome

    def _send_heartbeat(self) -> None:
        with self._cv:
            mode = self.rules.mode
        self._conn.mav.heartbeat_send(self._mav_type, wire.MAV_AUTOPILOT_PX4, px4_base_mode(mode),
                                      px4_custom_mode(mode), self._mav_state)
        self.counts["heartbeats_sent"] += 1

    def _send_telemetry(self) -> None:
        with self._cv:
            ms, (x, y, z), (vx, vy, vz), yaw, yaw_rate = self._state
        self._conn.mav.local_position_ned_send(ms, x, y, z, vx, vy, vz)
        self._conn.mav.attitude_send(ms, 0.0, 0.0, yaw, 0.0, 0.0, yaw_rate)
        self.counts["telemetry_sent"] += 1
