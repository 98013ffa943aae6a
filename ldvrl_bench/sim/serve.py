"""``ldvrl-bench sim serve``: the tracking world in real time as a standalone PX4-flavoured MAVLink vehicle.

One process is the vehicle: :class:`ServedSim` runs the env's episodes on the wall clock (every
``action_duration_s``, 0.5 s, the env steps once with the newest set-point: any velocity, body frame or local
NED, through :meth:`SimVehicle.command_for`; the target drives its path and the obstacles are the env
config's), answers MAVLink on its own link as :class:`~ldvrl_bench.sim.mavlink_vehicle.SimVehicle` does, and
publishes every camera frame (depth, RGB, segmentation) on a ZeroMQ PUB socket
(:mod:`ldvrl_runtime.io.zmq_camera`: the schema) spread over the step's wall time, the decide frame
``decision_budget_s`` before the next step, as ``sim-mavlink``'s realtime stepping does. A companion in
another process (``ldvrl-run --source zmq:tcp://127.0.0.1:5570 --sink mavlink --mavlink udpin:127.0.0.1:14540
--request-mode offboard``, or MAVSDK, or a script) closes the loop.

Episodes: the evaluation env seeds of ``--seeds`` (``evaluate``'s), one after the other. The first one
starts when the vehicle enters OFFBOARD (a companion took control), or after ``offboard_wait_s`` in any case;
until then the vehicle holds at the first episode's start pose and answers the link. Episode control on a
REP socket beside the camera (:class:`ControlServer`: status, reset to a seed, stop). With a flight recorder
(``--record FLIGHT.mcap``, :mod:`ldvrl_runtime.io.flight_mcap`), :func:`serve` also records every frame, the
target's true box (the segmentation mask's, at each decide frame), the set-point the vehicle flew at each step,
and the vehicle's and target's poses; there is no tracker here, so no decision channel.

Not modelled beyond the env: the world steps in 0.5 s chunks, so telemetry changes twice a second (it is
sent at 20 Hz); the multirotor does not tilt (roll = pitch = 0).
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Sequence
from typing import Any

from ldvrl_bench.sim.mavlink_source import SimMavlinkSource
from ldvrl_bench.sim.mavlink_vehicle import Setpoint, VehicleConfig
from ldvrl_runtime.actions import ActionSpeeds, VelocityCommand
from ldvrl_runtime.detectors.base import detection_to_box
from ldvrl_runtime.detectors.segmask import SegMaskDetector
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io.base import EpisodeEnd, EpisodeStart, Frame
from ldvrl_runtime.io.zmq_camera import DEFAULT_CAMERA, CameraPublisher, bound_socket, check_endpoint, require_zmq

#: PX4 SITL's offboard link: PX4 sends to UDP 14540 on localhost, where MAVSDK and offboard programs listen.
DEFAULT_MAVLINK = "udpout:127.0.0.1:14540"
RESET_OUTCOME = "reset"


class ServedSim(SimMavlinkSource):
    """The env on the wall clock behind a MAVLink vehicle, flying any velocity set-point (module docstring).

    Args:
        env_seeds, spec, speeds, env_kwargs: as :class:`~ldvrl_bench.sim.source.SimSource`.
        mavlink: the vehicle's connection string (default PX4 SITL's ``udpout:127.0.0.1:14540``).
        vehicle: the vehicle's link behaviour.
        offboard_wait_s: before the first episode, wait this long for OFFBOARD.
        decision_budget_s: the decide frame leaves this long before the next step.
        log: where one-line notices go.
    """

    name = "sim-serve"

    def __init__(self, env_seeds: Sequence[int], spec: FrameSpec, speeds: ActionSpeeds,
                 env_kwargs: dict[str, Any] | None = None, *, mavlink: str = DEFAULT_MAVLINK,
                 vehicle: VehicleConfig | None = None, offboard_wait_s: float = 60.0,
                 decision_budget_s: float = 0.1, log: Any = sys.stderr) -> None:
        super().__init__(env_seeds, spec, speeds, env_kwargs, vehicle_connection=mavlink, vehicle=vehicle,
                         stepping="realtime", offboard_wait_s=offboard_wait_s, decision_budget_s=decision_budget_s,
                         log=log)
        self._lock = threading.Lock()
        self._reset_requested = False
        self.current: dict[str, Any] = {"episode": None, "env_seed": None, "step": 0}
        #: Called with the command the vehicle flies at each step (a flight recorder's set-point channel).
        self.on_flown: Any = None

    # -- episode control (any thread) ---------------------------------------------------------------------
    def request_reset(self, seed: int | None = None) -> None:
        """End the running episode (outcome "reset"); the next one starts on ``seed`` (None: the next planned)."""
        with self._lock:
            e = self.current["episode"]
            if seed is not None:
                self.env_seeds.insert((e + 1) if e is not None else 0, int(seed))
            self._reset_requested = e is not None

    def request_stop(self) -> None:
        """No episode after the running one."""
        with self._lock:
            e = self.current["episode"]
            del self.env_seeds[(e + 1) if e is not None else 1:]

    def status(self) -> dict[str, Any]:
        with self._lock:
            return {**self.current, "mode": self.vehicle.mode, "planned_seeds": list(self.env_seeds)}

    # -- hooks ------------------------------------------------------------------------------------------
    def _episode_started(self, episode: int, seed: int, info: dict[str, Any]) -> None:
        with self._lock:
            self.current = {"episode": episode, "env_seed": seed, "step": 0}
            self._reset_requested = False
        super()._episode_started(episode, seed, info)

    def _stepped(self, info: dict[str, Any]) -> None:
        with self._lock:
            self.current["step"] = int(info["step"])
        super()._stepped(info)

    def _fly(self, flown: Setpoint | None) -> tuple[int | VelocityCommand, str]:
        command, why = self.vehicle.command_for(flown)
        if self.on_flown is not None:
            self.on_flown(command)
        return command, why

    def _next_action(self, step: int, decide_time_s: float) -> int | str | VelocityCommand:
        action = super()._next_action(step, decide_time_s)
        with self._lock:
            if self._reset_requested:
                self._reset_requested = False
                return RESET_OUTCOME
        return action


class ControlServer:
    """The episode-control side channel: a REP socket on its own thread (schema: ``ldvrl_runtime.io.zmq_camera``).

    Raises:
        ValueError: a bad endpoint or one that cannot be bound.
    """

    def __init__(self, served: ServedSim, endpoint: str) -> None:
        zmq = require_zmq()
        self.endpoint = check_endpoint(endpoint, what="--control")
        self._served = served
        self._sock = bound_socket(zmq.REP, self.endpoint, what="--control", linger_ms=0)
        self.requests = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-serve-control", daemon=True)
        self._thread.start()

    def answer(self, request: Any) -> dict[str, Any]:
        """The answer to one request (also what a test calls without a socket)."""
        if not isinstance(request, dict) or request.get("op") not in ("status", "reset", "stop"):
            return {"ok": False, "error": f"unknown request {request!r}: op is status, reset or stop"}
        op = request["op"]
        if op == "reset":
            seed = request.get("seed")
            if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
                return {"ok": False, "error": f"seed must be a non-negative integer or null, got {seed!r}"}
            self._served.request_reset(seed)
        elif op == "stop":
            self._served.request_stop()
        return {"ok": True, **self._served.status()}

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._sock.poll(100):
                try:
                    request = self._sock.recv_json()
                except ValueError:
                    request = None
                self.requests += 1
                self._sock.send_json(self.answer(request))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()


def serve(served: ServedSim, publisher: CameraPublisher, on_episode: Any = None,
          recorder: Any = None) -> list[dict[str, Any]]:
    """Run ``served``'s episodes, publishing every event; the per-episode records (seed, outcome, length).

    ``recorder`` (a :class:`~ldvrl_runtime.io.flight_mcap.FlightRecorder`, or None): every event, the true box at
    each decide frame and the set-point flown at each step (on the decide frame's time) are recorded too."""
    records: list[dict[str, Any]] = []
    truth: SegMaskDetector | None = None
    if recorder is not None:
        served.on_flown = lambda command: recorder.setpoint(recorder.decide_time_ns(), command, "vehicle")
    for event in served:
        publisher.publish(event)
        if recorder is not None:
            recorder.event(event)
            if isinstance(event, EpisodeStart):
                truth = None if event.target_id is None else SegMaskDetector(target_id=event.target_id)
            elif isinstance(event, Frame) and event.decide and truth is not None and event.seg is not None:
                box = detection_to_box(truth.detect(event.seg))
                seen = not bool((box < 0).all())
                recorder.box(recorder.decide_time_ns(), [float(v) for v in box] if seen else None,
                             "target (true box)" if seen else "target not in view")
        if isinstance(event, EpisodeEnd):
            rec = {"episode": event.episode, "env_seed": event.info.get("env_seed"), "outcome": event.outcome,
                   "success": event.success, "length": event.length}
            records.append(rec)
            if on_episode is not None:
                on_episode(rec)
    publisher.publish(None)
    return records


__all__ = ["DEFAULT_CAMERA", "DEFAULT_MAVLINK", "ControlServer", "ServedSim", "serve"]
