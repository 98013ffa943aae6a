"""A small fake autopilot for the MAVLink sink's tests: pymavlink on ``udpin:127.0.0.1:<free port>``.

It beats a HEARTBEAT (component 1) at ``heartbeat_hz`` once a client has spoken, records every
message it receives with its ``time.monotonic()`` receive time, and answers MAV_CMD_DO_SET_MODE with
a COMMAND_ACK (and then shows the mode in its heartbeat) when told to. ``others`` are further system ids
that beat on the same link (a shared radio: another vehicle's autopilot), each with its own heartbeat.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

from pymavlink import mavutil

PX4 = 12
ARDUPILOT = 3
QUADROTOR = 2
PX4_POSCTL = 3 << 16  # PX4 main mode 3 (POSCTL) in bits 16-23


@dataclass
class Received:
    t: float  # time.monotonic() at receipt
    msg: Any

    @property
    def type(self) -> str:
        return self.msg.get_type()


class FakeAutopilot:
    """The autopilot's half of the link, in a thread.

    Args:
        autopilot: MAV_AUTOPILOT of its heartbeat (12 PX4, 3 ArduPilot).
        custom_mode: its mode at start.
        heartbeat_hz: how often it beats (10 Hz keeps heartbeat-loss tests short).
        system: its MAVLink system id.
        mode_result: MAV_RESULT of its ACK to DO_SET_MODE (None: it never answers).
    """

    def __init__(self, *, autopilot: int = PX4, custom_mode: int = PX4_POSCTL, heartbeat_hz: float = 10.0,
                 system: int = 1, mode_result: int | None = 0, mav_type: int = QUADROTOR) -> None:
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=system, source_component=1)
        self.port = self.conn.port.getsockname()[1]
        self.autopilot, self.custom_mode, self.mav_type = autopilot, custom_mode, mav_type
        self.heartbeat_period = 1.0 / heartbeat_hz
        self.mode_result = mode_result
        self.beating = True
        self.system = system
        self.others: list[int] = []  # other vehicles' autopilots on this link: they beat even when we do not
        self.received: list[Received] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def out(self) -> str:
        """The sink's connection string to this autopilot."""
        return f"udpout:127.0.0.1:{self.port}"

    def _run(self) -> None:
        next_beat = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.conn.clients and now >= next_beat:
                for sysid in ([self.system] if self.beating else []) + list(self.others):
                    self.conn.mav.srcSystem = sysid
                    self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR if self.mav_type == QUADROTOR
                                                 else self.mav_type, self.autopilot, 1 | 128, self.custom_mode, 4)
                self.conn.mav.srcSystem = self.system
                next_beat = now + self.heartbeat_period
            msg = self.conn.recv_match(blocking=True, timeout=0.002)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            with self._lock:
                self.received.append(Received(time.monotonic(), msg))
            if msg.get_type() == "COMMAND_LONG" and msg.command == 176 and self.mode_result is not None:
                self.conn.mav.command_ack_send(176, self.mode_result)
                if self.mode_result == 0:
                    self.custom_mode = int(msg.param2) << 16 if self.autopilot == PX4 else int(msg.param2)

    def messages(self, kind: str, since: float = float("-inf")) -> list[Received]:
        with self._lock:
            return [r for r in self.received if r.type == kind and r.t >= since]

    def setpoints(self, since: float = float("-inf")) -> list[Received]:
        return self.messages("SET_POSITION_TARGET_LOCAL_NED", since)

    def wait_for(self, predicate, timeout: float = 2.0) -> Received | None:
        """The first received message (in order) for which ``predicate(r)`` holds, waiting up to ``timeout``."""
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            with self._lock:
                new = self.received[seen:]
            for r in new:
                if predicate(r):
                    return r
            seen += len(new)
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.002)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.conn.close()
