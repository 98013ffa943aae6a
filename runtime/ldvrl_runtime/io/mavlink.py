"""The MAVLink offboard sink: the tracker's commands streamed to a PX4 or ArduPilot autopilot, with failsafes.

``MavlinkSink(MavlinkOptions("udpin:0.0.0.0:14540"), speeds)`` opens the link (any pymavlink
connection string the wire module accepts), waits for the autopilot's HEARTBEAT (component 1,
autopilot not INVALID; it learns the vehicle's system id there), then starts one background thread
that owns the connection and, on the wall clock (``time.monotonic``):

* beats this companion computer's HEARTBEAT at 1 Hz (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID,
  system status ACTIVE, component 191 MAV_COMP_ID_ONBOARD_COMPUTER, the vehicle's system id);
* sends the *current* set-point every ``1 / rate_hz`` seconds (conventions in
  :mod:`ldvrl_runtime.io.mavlink_wire`). ``send`` only replaces the current set-point: whatever the
  tracker does, two set-points never leave less than one period apart (at most ``rate_hz`` a second);
  a command that is not one of the action table's commands for the policy's speeds is replaced by
  Hover and counted (``refused``), and one beyond the operator's speed envelope is clamped into it
  and counted (``clamped``);
* **frame timeout**: no ``tick`` (a camera frame) for ``frame_timeout_s`` -> the thread itself switches
  the set-point to Hover (it does not depend on the source loop, which is what stalled); after
  ``frame_timeout_action_after_s`` more seconds, ``land`` or ``return`` sends MAV_CMD_NAV_LAND /
  MAV_CMD_NAV_RETURN_TO_LAUNCH once and latches Hover (the autopilot has taken over); ``hold`` keeps
  streaming zero and the tracker's next decision resumes when frames come back. The watchdog is armed
  by the first frame (until then the set-point is Hover anyway);
* **heartbeat loss**: no autopilot HEARTBEAT for ``heartbeat_timeout_s`` -> streaming stops, one line is
  logged, and the next ``send`` / ``tick`` raises :class:`LinkLost` (exit 1 in ``ldvrl-run``): the
  vehicle's own offboard-loss failsafe (PX4 ``COM_OF_LOSS_T`` / ``COM_OBL_RC_ACT``) takes over.

The sink never arms and, by default, never changes mode: it reports the vehicle's mode from its
heartbeats (``describe()["vehicle"]``). ``request_mode="offboard"|"guided"`` sends MAV_CMD_DO_SET_MODE
after one second of streaming and waits for the ACK and the mode in the heartbeat. ``close`` (also on
Ctrl-C, and on SIGTERM inside :func:`sigterm_as_exit`) stops the thread and writes one final zero
set-point on the wire.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import threading
import time
from typing import Any

from ldvrl_runtime.actions import N_ACTIONS, ActionSpeeds, SpeedEnvelope, VelocityCommand
from ldvrl_runtime.errors import CommandFailure, interruptible
from ldvrl_runtime.io import mavlink_wire as wire
from ldvrl_runtime.io.base import HOVER_COMMAND, Sink

log = logging.getLogger(__name__)

#: What to install when pymavlink is missing.
MAVLINK_EXTRA = "pip install 'ldvrl-bench[mavlink]'"
HEARTBEAT_PERIOD_S = 1.0


class LinkLost(CommandFailure):
    """The autopilot stopped beating: streaming stopped (``ldvrl-run`` exits 1)."""


def _mavutil() -> Any:
    try:
        from pymavlink import mavutil
    except ImportError:
        raise ValueError(f"the mavlink sink needs pymavlink, which is not installed: {MAVLINK_EXTRA}") from None
    return mavutil


#: Within the block SIGINT and SIGTERM raise :class:`~ldvrl_runtime.errors.Interrupted` (exit 130 / 143), so
#: ``with sink:`` closes and the final zero set-point leaves.
sigterm_as_exit = interruptible


#: Seconds of set-point streaming before a mode request: PX4's guide asks for the stream "for more than a second"
#: before OFFBOARD is engaged; 1.5 s keeps a margin over that (exactly 1.0 s was refused about half the time by
#: a vehicle that counts the second itself).
PRESTREAM_S = 1.5


class MavlinkSink(Sink):
    """Streams the tracker's commands as body-frame velocity set-points (module docstring).

    Args:
        options: the link's settings (:class:`~ldvrl_runtime.io.mavlink_wire.MavlinkOptions`).
        speeds: the policy's action speeds: the only commands that may leave are their eight.
        envelope: the operator's speed limits (:class:`~ldvrl_runtime.actions.SpeedEnvelope`; default: the
            shipped table's speeds): every command is clamped into it before it leaves.

    Raises:
        ValueError: pymavlink is missing, or a mode request does not fit the vehicle's autopilot.
        CommandFailure: the link cannot be opened, no autopilot heartbeat within ``wait_s``, or the
            requested mode was refused or never shown (after a final zero set-point).
    """

    name = "mavlink"

    def __init__(self, options: wire.MavlinkOptions, speeds: ActionSpeeds,
                 envelope: SpeedEnvelope | None = None) -> None:
        # no tick-driven repeats or heartbeat: the thread streams on the wall clock
        super().__init__(envelope=envelope)
        mavutil = _mavutil()
        self.options, self.speeds = options, speeds
        self.period_s = 1.0 / options.rate_hz
        self._allowed = frozenset(speeds.command(a) for a in range(N_ACTIONS))
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._stop = False
        self._thread: threading.Thread | None = None
        self._conn: Any = None
        self._current: tuple[VelocityCommand, float] = (HOVER_COMMAND, 0.0)
        self._fresh = False
        self._frame_wall: float | None = None
        self._frame_src: float | None = None
        self._timeout_state: str | None = None  # None, "hover" (frame timeout), "action" (land/return sent)
        self._outbox: list[tuple[int, tuple[float, ...]]] = []
        self._last_setpoint_wall = -math.inf
        self._last_decision_wall = -math.inf  # when the newest new set-point (not a repeat) left
        self._last_ap_heartbeat = -math.inf
        self._acks: dict[int, int] = {}
        self.lost: str | None = None
        self.events: list[dict[str, Any]] = []
        self.counts.update(setpoints=0, superseded=0, refused=0, held_after_action=0, frame_timeout=0,
                           frame_timeout_action=0, command_long=0)
        self.vehicle: dict[str, Any] = {"system": 1, "component": wire.MAV_COMP_ID_AUTOPILOT1, "autopilot": None,
                                        "mav_type": None, "mode": None, "armed": None, "modes_seen": []}
        device, baud = wire.check_connection(options.connection)
        self._t0 = time.monotonic()
        try:
            self._conn = mavutil.mavlink_connection(device, baud=baud or 57600, source_system=1,
                                                    source_component=wire.MAV_COMP_ID_ONBOARD_COMPUTER)
        except Exception as exc:  # pymavlink raises whatever its transport raises (socket, serial, import)
            self.closed = True
            self._close_pipe()
            raise CommandFailure(f"cannot open --mavlink {options.connection}: {exc}") from None
        try:
            self._wait_for_autopilot()
            self._thread = threading.Thread(target=self._stream, name="mavlink-stream", daemon=True)
            self._stream_start = time.monotonic()
            self._thread.start()
            if options.request_mode is not None:
                self._request_mode(options.request_mode)
        except BaseException:
            self.close()
            raise

    # -- the tracker's side ---------------------------------------------------------------------------
    def send(self, command: VelocityCommand, timestamp_s: float, action: int | None = None) -> None:
        """Replace the current set-point (it leaves at the next slot of the stream).

        A command that is not one of the table's becomes Hover (``refused``); one of the table's beyond the
        envelope is clamped into it (``clamped``, by :meth:`Sink.send`).
        """
        self._raise_if_lost()
        if command not in self._allowed:
            with self._lock:
                self.counts["refused"] += 1
            command = HOVER_COMMAND
        super().send(command, timestamp_s, action)

    def tick(self, timestamp_s: float) -> None:
        """A camera frame arrived (feeds the frame-timeout watchdog)."""
        self._raise_if_lost()
        with self._lock:
            self._frame_wall, self._frame_src = time.monotonic(), float(timestamp_s)
            if self._timeout_state == "hover":
                self._timeout_state = None
                self._event("frames_resumed")
        super().tick(timestamp_s)

    def close(self, timestamp_s: float | None = None) -> None:
        """Stop streaming and write the final zero set-point (it carries the time it was decided)."""
        if self.closed:
            return
        super().close(self._source_now() if timestamp_s is None else timestamp_s)

    def describe(self) -> dict[str, Any]:
        with self._lock:
            return {**super().describe(), **self.options.describe(), "vehicle": dict(self.vehicle),
                    "link_lost": self.lost, "events": list(self.events), "type_mask": wire.VELOCITY_YAW_RATE_MASK,
                    "coordinate_frame": "MAV_FRAME_BODY_NED"}

    def _write(self, command: VelocityCommand, timestamp_s: float, kind: str, action: int | None) -> None:
        with self._lock:
            if kind == "command" and self._timeout_state == "action":
                self.counts["held_after_action"] += 1
                command = HOVER_COMMAND
            if self._fresh:
                self.counts["superseded"] += 1
            self._current, self._fresh = (command, float(timestamp_s)), True
        self._wake()  # a new decision may leave at once (see _stream_loop)

    def _close(self) -> None:
        with self._lock:
            self._stop = True
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._conn is not None:
            # the final zero keeps the rate limit too (it waits at most one period)
            time.sleep(max(0.0, self._last_setpoint_wall + self.period_s - time.monotonic()))
            with contextlib.suppress(OSError):
                self._send_setpoint(*self._current)
            with contextlib.suppress(OSError):
                self._conn.close()
        self._close_pipe()

    # -- helpers on the caller's thread ---------------------------------------------------------------
    def _raise_if_lost(self) -> None:
        if self.lost is not None:
            raise LinkLost(self.lost)

    def _source_now(self) -> float:
        """The source's clock now: the newest frame's time plus the wall time since it came."""
        with self._lock:
            if self._frame_src is None or self._frame_wall is None:
                return self._current[1]
            return self._frame_src + (time.monotonic() - self._frame_wall)

    def _wait_for_autopilot(self) -> None:
        opts = self.options
        deadline = time.monotonic() + opts.wait_s
        next_beat = 0.0
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise CommandFailure(f"no autopilot heartbeat on {opts.connection} within {opts.wait_s:g} s")
            if now >= next_beat:  # a udpout peer learns our address from it
                self._send_heartbeat()
                next_beat = now + HEARTBEAT_PERIOD_S
            msg = self._conn.recv_match(type="HEARTBEAT", blocking=True,
                                        timeout=max(0.001, min(deadline, next_beat) - now))
            if msg is not None and self._is_autopilot(msg, learning=True):
                self._on_heartbeat(msg)
                return

    def _request_mode(self, request: str) -> None:
        with self._lock:
            autopilot = self.vehicle["autopilot"]
        try:
            params = wire.mode_request_params(request, autopilot)
        except ValueError as exc:
            raise CommandFailure(str(exc)) from None
        want = wire.MODE_REQUESTS[request][1]
        time.sleep(max(0.0, self._stream_start + PRESTREAM_S - time.monotonic()))
        with self._lock:
            self._outbox.append((wire.MAV_CMD_DO_SET_MODE, params))
            self._event("mode_requested", mode=want)
        self._wake()
        deadline = time.monotonic() + self.options.wait_s
        with self._changed:
            while True:
                result = self._acks.get(wire.MAV_CMD_DO_SET_MODE)
                if result is not None and result != wire.MAV_RESULT_ACCEPTED:
                    name = wire.MAV_RESULT_NAMES.get(result, str(result))
                    raise CommandFailure(f"the vehicle on {self.options.connection} refused {want}: "
                                         f"MAV_RESULT_{name}")
                if result is not None and self.vehicle["mode"] == want:
                    return
                left = deadline - time.monotonic()
                if left <= 0 or self.lost is not None:
                    raise CommandFailure(f"no {want} on {self.options.connection} within {self.options.wait_s:g} s "
                                         f"(ack: {'none' if result is None else 'accepted'}, mode: "
                                         f"{self.vehicle['mode']})")
                self._changed.wait(left)

    # -- the stream thread ----------------------------------------------------------------------------
    def _stream(self) -> None:
        try:
            self._stream_loop()
        except Exception as exc:  # a transport error ends the link like a lost heartbeat, never silently
            self._lose(time.monotonic(), f"the link failed ({type(exc).__name__}: {exc})")

    def _stream_loop(self) -> None:
        opts = self.options
        next_beat = time.monotonic()
        fds = [self._wake_r] + ([self._conn.fd] if getattr(self._conn, "fd", None) is not None else [])
        while True:
            with self._lock:
                if self._stop:
                    return
            now = time.monotonic()
            self._drain()
            if now - self._last_ap_heartbeat > opts.heartbeat_timeout_s:
                self._lose(now)
                return
            self._watchdog(now)
            if now >= next_beat:
                self._send_heartbeat()
                next_beat = max(next_beat + HEARTBEAT_PERIOD_S, now)
            self._flush_outbox()
            # Repeats keep the fixed period. A NEW set-point does not wait for the next repeat slot: it leaves as
            # soon as the previous new one is a period old (so at most `rate` decisions a second, and at most
            # twice that many set-points in all), which takes the stream's phase out of the decision latency.
            with self._lock:
                fresh = self._fresh
            due_send = self._last_decision_wall + self.period_s if fresh else self._last_setpoint_wall + self.period_s
            if fresh and self._last_setpoint_wall + self.period_s < due_send:
                due_send = self._last_setpoint_wall + self.period_s
            if now >= due_send:
                with self._lock:
                    current, fresh, self._fresh = self._current, self._fresh, False
                self._send_setpoint(*current)
                if fresh:
                    self._last_decision_wall = self._last_setpoint_wall
                else:
                    self.counts["repeat"] += 1
                due_send = self._last_setpoint_wall + self.period_s
            due = min(due_send, next_beat,
                      self._last_ap_heartbeat + opts.heartbeat_timeout_s + 1e-3, self._watchdog_due())
            timeout = max(0.0, due - time.monotonic())
            if len(fds) == 1:  # no descriptor to wait on (some transports): poll
                timeout = min(timeout, 0.005)
            ready, _, _ = select.select(fds, [], [], timeout)
            if self._wake_r in ready:
                with contextlib.suppress(BlockingIOError, OSError):
                    os.read(self._wake_r, 512)

    def _drain(self) -> None:
        while True:
            msg = self._conn.recv_match(blocking=False)
            if msg is None:
                return
            kind = msg.get_type()
            if kind == "HEARTBEAT" and self._is_autopilot(msg):
                self._on_heartbeat(msg)
            elif kind == "COMMAND_ACK" and msg.get_srcSystem() == self.vehicle["system"]:
                with self._changed:
                    self._acks[int(msg.command)] = int(msg.result)
                    self._changed.notify_all()

    def _watchdog(self, now: float) -> None:
        opts = self.options
        with self._lock:
            if self._frame_wall is None or self._timeout_state == "action":
                return
            silent = now - self._frame_wall
            if self._timeout_state is None and silent > opts.frame_timeout_s:
                self._current = (HOVER_COMMAND, self._frame_src + silent if self._frame_src is not None else 0.0)
                self._fresh, self._timeout_state = True, "hover"
                self.counts["frame_timeout"] += 1
                self._event("frame_timeout", silent_s=round(silent, 4))
            command = wire.FRAME_TIMEOUT_ACTIONS[opts.frame_timeout_action]
            if (self._timeout_state == "hover" and command is not None
                    and silent > opts.frame_timeout_s + opts.frame_timeout_action_after_s):
                self._timeout_state = "action"
                self._outbox.append((command, ()))
                self.counts["frame_timeout_action"] += 1
                self._event("frame_timeout_action", action=opts.frame_timeout_action, silent_s=round(silent, 4))

    def _watchdog_due(self) -> float:
        opts = self.options
        with self._lock:
            if self._frame_wall is None or self._timeout_state == "action":
                return math.inf
            if self._timeout_state is None:
                return self._frame_wall + opts.frame_timeout_s + 1e-3
            if wire.FRAME_TIMEOUT_ACTIONS[opts.frame_timeout_action] is None:
                return math.inf
            return self._frame_wall + opts.frame_timeout_s + opts.frame_timeout_action_after_s + 1e-3

    def _lose(self, now: float, why: str | None = None) -> None:
        why = why or (f"autopilot heartbeat lost: none for {now - self._last_ap_heartbeat:.1f} s "
                      f"(limit {self.options.heartbeat_timeout_s:g} s)")
        with self._changed:
            self.lost = (f"{why} on {self.options.connection}; set-points stopped, the vehicle's offboard-loss "
                         f"failsafe takes over")
            self._event("heartbeat_lost")
            self._changed.notify_all()
        log.error(self.lost)

    def _flush_outbox(self) -> None:
        with self._lock:
            pending, self._outbox = self._outbox, []
        for command, params in pending:
            p = list(params) + [0.0] * (7 - len(params))
            if command in (wire.MAV_CMD_NAV_LAND, wire.MAV_CMD_NAV_RETURN_TO_LAUNCH):
                p[4:7] = [math.nan] * 3  # land / return where the vehicle is: no coordinates
            self._conn.mav.command_long_send(self.vehicle["system"], self.vehicle["component"], command, 0, *p)
            self.counts["command_long"] += 1

    # -- wire ---------------------------------------------------------------------------------------
    def _is_autopilot(self, msg: Any, learning: bool = False) -> bool:
        if msg.get_srcComponent() != wire.MAV_COMP_ID_AUTOPILOT1 or msg.autopilot == wire.MAV_AUTOPILOT_INVALID:
            return False
        return learning or msg.get_srcSystem() == self.vehicle["system"]

    def _on_heartbeat(self, msg: Any) -> None:
        mode = wire.vehicle_mode(int(msg.autopilot), int(msg.type), int(msg.custom_mode))
        with self._changed:
            self._last_ap_heartbeat = time.monotonic()
            system = int(msg.get_srcSystem())
            if system != self.vehicle["system"] or self.vehicle["autopilot"] is None:
                self._conn.mav.srcSystem = system  # the companion computer speaks as part of the vehicle
            if mode != self.vehicle["mode"]:
                self.vehicle["modes_seen"].append(mode)
            self.vehicle.update(system=system, autopilot=int(msg.autopilot), mav_type=int(msg.type), mode=mode,
                                autopilot_name=wire.AUTOPILOT_NAMES.get(int(msg.autopilot), str(msg.autopilot)),
                                armed=bool(int(msg.base_mode) & wire.MAV_MODE_FLAG_SAFETY_ARMED))
            self._changed.notify_all()

    def _send_heartbeat(self) -> None:
        self._conn.mav.heartbeat_send(wire.MAV_TYPE_ONBOARD_CONTROLLER, wire.MAV_AUTOPILOT_INVALID, 0, 0,
                                      wire.MAV_STATE_ACTIVE)
        self.counts["heartbeat"] += 1

    def _send_setpoint(self, command: VelocityCommand, t_s: float) -> None:
        f = wire.setpoint_fields(command)
        self._conn.mav.set_position_target_local_ned_send(
            wire.time_boot_ms(t_s), self.vehicle["system"], self.vehicle["component"], wire.MAV_FRAME_BODY_NED,
            wire.VELOCITY_YAW_RATE_MASK, 0.0, 0.0, 0.0, f["vx"], f["vy"], f["vz"], 0.0, 0.0, 0.0, 0.0, f["yaw_rate"])
        self._last_setpoint_wall = time.monotonic()
        self.counts["setpoints"] += 1

    def _event(self, kind: str, **info: Any) -> None:
        """Record a failsafe or link event (caller holds the lock): wall seconds since the link opened."""
        self.events.append({"event": kind, "t_wall_s": round(time.monotonic() - self._t0, 4), **info})

    def _wake(self) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self._wake_w, b"x")

    def _close_pipe(self) -> None:
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._wake_r = self._wake_w = -1
