"""``ldvrl-run --source sim-mavlink``: the simulator flown through real MAVLink messages over UDP.

The source yields the same events as the ``sim`` source (:class:`~ldvrl_bench.sim.source.SimEpisodes`:
EpisodeStart, each step's frames, EpisodeEnd with the env's outcome) but it is **not** a closed-loop
source: it has no ``actuate``. The tracker's commands reach the world only through the MAVLink sink
(``--sink mavlink``), over UDP, to the :class:`~ldvrl_bench.sim.mavlink_vehicle.SimVehicle` this source
starts on the matching end of the sink's connection string (the sink's ``udpout:127.0.0.1:14540`` ->
the vehicle's ``udpin:127.0.0.1:14540``).

Stepping:

* **lock-step** (default): after a step's frames are yielded (newest timestamp t), the env steps once a
  set-point carrying ``time_boot_ms >= round(t * 1000)`` has arrived: the sink stamps each set-point
  with its decision's time, so a repeat of the previous decision does not count. No answer within
  ``answer_timeout_s`` (2 s): the step is taken with Hover and counted, like a vehicle whose companion
  went silent. The result equals the in-process loop's on the same seeds (same actions).
* **realtime**: the env steps every ``action_duration_s`` of wall time with the newest set-point, late or
  not (what a real vehicle sees; a late answer is counted). A step's frames are handed over spread
  across its wall time like a camera's, the decide frame ``decision_budget_s`` (0.1 s) before the next
  step, so a sink's frame-timeout watchdog sees a steady stream.

The frame clock runs on over episodes (a vehicle's time since boot), and a set-point answers a step only
if it arrived after the step's decide frame was handed over (the vehicle's :meth:`SimVehicle.mark`),
so neither a set-point of an earlier step nor the sink's frame-timeout Hover (stamped ahead of the
frames, on the source clock extrapolated by wall time) can answer a later step.

Unless ``start_in_offboard``, the vehicle starts in AUTO.LOITER: before the first frame, the source waits
up to ``offboard_wait_s`` for OFFBOARD (``ldvrl-run --request-mode offboard``, whose sink streams Hover
from link-up and asks after one second; or a pilot's switch). Without it the vehicle holds position:
every step is Hover, counted as ``hold_steps`` and said once on stderr.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any

from ldvrl_bench.sim.config import EnvConfig
from ldvrl_bench.sim.mavlink_vehicle import OFFBOARD, Setpoint, SimVehicle, VehicleConfig, vehicle_endpoint
from ldvrl_bench.sim.source import SimEpisodes
from ldvrl_bench.sim.uav import wrap_angle
from ldvrl_runtime.actions import ActionSpeeds, VelocityCommand
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io import mavlink_wire as wire
from ldvrl_runtime.seeds import eval_env_seeds
from ldvrl_runtime.timing import TimingResult

STEPPING = ("lockstep", "realtime")
#: The sink's default connection string (ldvrl-run --mavlink).
DEFAULT_SINK_CONNECTION = "udpout:127.0.0.1:14540"


class SimMavlinkSource(SimEpisodes):
    """The simulator behind a MAVLink vehicle (module docstring).

    Args:
        env_seeds, spec, speeds, env_kwargs: as :class:`~ldvrl_bench.sim.source.SimSource`.
        vehicle_connection: the connection the vehicle opens (``udpin:127.0.0.1:0`` picks a free port).
        vehicle: the vehicle's link behaviour (``start_in_offboard`` etc.).
        stepping: "lockstep" or "realtime".
        answer_timeout_s: lock-step: wait this long for a set-point answering the frames, then Hover.
        offboard_wait_s: before the first episode, wait this long for OFFBOARD (0: do not wait).
        decision_budget_s: realtime: a step's frames are handed over across its wall time, the last one
            this long before the env's next step (the time the decision has to arrive).
        log: where the one-line notices go (stderr; None: nowhere).

    Raises:
        ValueError: a bad option, or a link the vehicle cannot open.
    """

    name = "sim-mavlink"
    continuous_clock = True

    def __init__(self, env_seeds: Sequence[int], spec: FrameSpec, speeds: ActionSpeeds,
                 env_kwargs: dict[str, Any] | None = None, *, vehicle_connection: str = "udpin:127.0.0.1:14540",
                 vehicle: VehicleConfig | None = None, stepping: str = "lockstep", answer_timeout_s: float = 2.0,
                 offboard_wait_s: float = 10.0, decision_budget_s: float = 0.1, log: Any = sys.stderr) -> None:
        if stepping not in STEPPING:
            raise ValueError(f"stepping must be one of {STEPPING}, got {stepping!r}")
        if not answer_timeout_s > 0:
            raise ValueError(f"answer_timeout_s must be > 0, got {answer_timeout_s!r}")
        if not offboard_wait_s >= 0:
            raise ValueError(f"offboard_wait_s must be >= 0, got {offboard_wait_s!r}")
        duration = EnvConfig.from_dict(dict(env_kwargs or {})).action_duration_s
        if not 0 < decision_budget_s < duration:
            raise ValueError(f"decision_budget_s must be in (0, action_duration_s = {duration:g}), "
                             f"got {decision_budget_s!r}")
        super().__init__(env_seeds, spec, speeds, env_kwargs)
        self.stepping, self.answer_timeout_s, self.offboard_wait_s, self.log = \
            stepping, answer_timeout_s, offboard_wait_s, log
        self.decision_budget_s = decision_budget_s
        try:
            self.vehicle = SimVehicle(vehicle_connection, speeds, vehicle)
        except ValueError:
            self.env.close()
            raise
        #: Per step: the action (or command) the vehicle flew and why ("offboard", "hold_mode", "off_table",
        #: "no_setpoint").
        self.flown: list[tuple[int | VelocityCommand, str]] = []
        self.counts = {"answer_timeouts": 0, "late_answers": 0, "offboard_waits": 0, "offboard_wait_timeouts": 0,
                       "realtime_overruns": 0}
        self._warned_hold = False
        self._episode_wall_s = 0.0
        self._prev: tuple[float, list[float], float] | None = None
        self._mark = 0

    # -- SimEpisodes hooks ------------------------------------------------------------------------------
    def _episode_started(self, episode: int, seed: int, info: dict[str, Any]) -> None:
        self._prev = None
        self._publish(info)
        if episode == 0 and self.offboard_wait_s > 0 and self.vehicle.mode != OFFBOARD:
            # before the first frame: the sink streams (Hover) from link-up and may ask for OFFBOARD
            self.counts["offboard_waits"] += 1
            if not self.vehicle.wait_mode(OFFBOARD, self.offboard_wait_s):
                self.counts["offboard_wait_timeouts"] += 1
        self._episode_wall_s = time.monotonic()

    def _stepped(self, info: dict[str, Any]) -> None:
        self._publish(info)

    def _before_frame(self, step: int, index: int) -> None:
        if self.stepping != "realtime":
            return
        n, dt = self.config.n_frames, self.config.action_duration_s
        due = self._episode_wall_s + step * dt + (index + 1) * (dt - self.decision_budget_s) / n
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)

    def _before_decide(self) -> None:
        self._mark = self.vehicle.mark()

    def _fly(self, flown: Setpoint | None) -> tuple[int | VelocityCommand, str]:
        """What the vehicle flies for the newest set-point, and why: here an action of the table
        (:meth:`SimVehicle.action_for`); ``sim serve`` flies any velocity."""
        return self.vehicle.action_for(flown)

    def _next_action(self, step: int, decide_time_s: float) -> int | str | VelocityCommand:
        ms = wire.time_boot_ms(decide_time_s)
        if self.stepping == "lockstep":
            answer = self.vehicle.wait_answer(ms, self._mark, self.answer_timeout_s)
            if answer is None:
                self.counts["answer_timeouts"] += 1
            flown = answer
        else:
            deadline = self._episode_wall_s + (step + 1) * self.config.action_duration_s
            wait = deadline - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            else:
                self.counts["realtime_overruns"] += 1
            answer = self.vehicle.wait_answer(ms, self._mark, 0.0)
            if answer is None:
                self.counts["late_answers"] += 1
            flown = self.vehicle.latest()
        if answer is not None:
            self._latency_since_handoff(answer.received_s)
        end = self.vehicle.take_end_request()
        if end is not None:
            return end
        action, why = self._fly(flown)
        if why == "hold_mode" and not self._warned_hold and self.log is not None:
            self._warned_hold = True
            print(f"sim-mavlink: the vehicle is in {self.vehicle.mode}, not OFFBOARD: it holds position "
                  f"(ask for OFFBOARD: ldvrl-run --request-mode offboard)", file=self.log)
        self.flown.append((action, why))
        return action

    def _publish(self, info: dict[str, Any]) -> None:
        """Telemetry from the env's info at ``now_s``; velocities are the last step's means (the env reports
        poses, not velocities)."""
        t, pos, yaw = self.now_s, [float(v) for v in info["uav_position"]], float(info["uav_yaw"])
        vel, rate = [0.0, 0.0, 0.0], 0.0
        if self._prev is not None and t > self._prev[0]:
            pt, ppos, pyaw = self._prev
            vel = [(a - b) / (t - pt) for a, b in zip(pos, ppos, strict=True)]
            rate = wrap_angle(yaw - pyaw) / (t - pt)
        self._prev = (t, pos, yaw)
        self.vehicle.publish_state(t, pos, yaw, vel, rate)

    # -- reporting ------------------------------------------------------------------------------------
    def latency_summary(self) -> dict[str, Any] | None:
        """Frame handed to the tracker -> the set-point answering it received by the vehicle (ms)."""
        if not self.command_latency_ms:
            return None
        s = TimingResult(self.command_latency_ms).summary()
        s.pop("samples_ms")
        return s

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "stepping": self.stepping, "answer_timeout_s": self.answer_timeout_s,
                "offboard_wait_s": self.offboard_wait_s, "counts": dict(self.counts),
                "vehicle": self.vehicle.describe(), "frame_to_setpoint_ms": self.latency_summary()}

    def close(self) -> None:
        """Stop the vehicle (its link and thread); the env closes when iteration ends."""
        self.vehicle.close()
        self.env.close()

    def __enter__(self) -> SimMavlinkSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_sim_mavlink_source(*, spec: FrameSpec, speeds: ActionSpeeds, episodes: int = 20,
                            seeds: Sequence[int] = (0,), env_kwargs: dict[str, Any] | None = None,
                            mavlink: str | None = None, stepping: str = "lockstep", start_in_offboard: bool = False,
                            **_: Any) -> SimMavlinkSource:
    """Entry point ``ldvrl_runtime.sources: sim-mavlink``: ``evaluate``'s env seeds, the vehicle on the end of
    the link that answers ``mavlink`` (the sink's connection string; default ``udpout:127.0.0.1:14540``)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    conn = vehicle_endpoint(mavlink or DEFAULT_SINK_CONNECTION)
    return SimMavlinkSource(eval_env_seeds(seeds, episodes), spec, speeds, env_kwargs, vehicle_connection=conn,
                            vehicle=VehicleConfig(start_in_offboard=start_in_offboard), stepping=stepping)
