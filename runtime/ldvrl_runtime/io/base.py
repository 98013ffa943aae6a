"""What flows in and out of the tracker: source events (frames, episode boundaries) and sinks.

A **source** is an iterable of events, in order:

* :class:`EpisodeStart` (an episode begins: its id, env seed, the target's segmentation id, the
  nominal frame period),
* :class:`Frame` (one camera frame: depth, and optionally RGB and segmentation, with its timestamp;
  ``decide=True`` marks the frame after which a command is due),
* :class:`EpisodeEnd` (the episode's outcome, when the source knows one).

A *closed-loop* source (the simulator) also takes the commands: :class:`ClosedLoopSource` adds
``actuate(command)``, called once after every ``decide`` frame, before the next event is drawn.

A **sink** takes :class:`VelocityCommand` s. :class:`Sink` is built for a flight-controller link
(a MAVLink offboard sink is the intended next one): ``send`` writes a new command; ``tick`` is the
loop's clock, with which a sink with ``rate_hz`` repeats the last command at a fixed rate (offboard
modes drop out when set-points stop) and calls ``heartbeat`` at ``heartbeat_hz``; ``close`` always
ends with the ``failsafe`` command (Hover: zero velocity) so that a stopped tracker leaves the vehicle
holding position, not flying its last command.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ldvrl_runtime.actions import Action, ActionSpeeds, SpeedEnvelope, VelocityCommand

#: The failsafe command: zero velocity (what Hover commands, whatever the speeds).
HOVER_COMMAND = ActionSpeeds().command(int(Action.HOVER))


@dataclass(frozen=True)
class EpisodeStart:
    """An episode begins: the tracker resets its frame buffer.

    Attributes:
        episode: index of the episode in this source (0, 1, ...).
        env_seed: the simulator's reset seed (None for live cameras).
        target_id: segmentation id of the target (what the ``seg`` detector looks for), if known.
        frame_period_s: nominal time between frames (the frame-fault policy's unit of time).
        info: anything else the source wants to report (world seed, recorder...).
    """

    episode: int
    env_seed: int | None = None
    target_id: int | None = None
    frame_period_s: float = 0.1
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Frame:
    """One camera frame.

    Attributes:
        timestamp_s: capture time in seconds on the source's clock (monotonic within an episode).
        depth_m: planar depth (H, W) float, metres.
        rgb: (H, W, 3) uint8.
        seg: (H, W) integer segmentation ids.
        decide: a command is due after this frame.
        recorded_action: the action a recording took at this decision (replays only).
    """

    timestamp_s: float
    depth_m: np.ndarray | None = None
    rgb: np.ndarray | None = None
    seg: np.ndarray | None = None
    decide: bool = False
    recorded_action: int | None = None

    def channel(self, kind: str) -> np.ndarray | None:
        """The image of ``kind`` ("depth", "rgb" or "segmentation"), or None when the frame lacks it."""
        return {"depth": self.depth_m, "rgb": self.rgb, "segmentation": self.seg}[kind]


@dataclass(frozen=True)
class EpisodeEnd:
    """An episode ended.

    Attributes:
        episode: index of the episode.
        outcome: "success", "collision", "lost", "truncated"... (None when unknown).
        success: whether it counts as a success (None when unknown).
        length: decisions taken in it.
        info: anything else (return, recorder's outcome...).
    """

    episode: int
    outcome: str | None = None
    success: bool | None = None
    length: int = 0
    info: dict[str, Any] = field(default_factory=dict)


Event = EpisodeStart | Frame | EpisodeEnd


@runtime_checkable
class Source(Protocol):
    """An iterable of :data:`Event` s; ``describe()`` says what it is for result files."""

    def __iter__(self) -> Iterator[Event]: ...

    def describe(self) -> dict[str, Any]: ...


@runtime_checkable
class ClosedLoopSource(Source, Protocol):
    """A source whose next frames depend on the commands (the simulator)."""

    def actuate(self, command: VelocityCommand) -> None: ...


class Sink:
    """Base of every command sink (see the module docstring for the rate / heartbeat / failsafe design).

    Subclasses implement :meth:`_write` (and :meth:`_close` when they hold a resource); a link that
    needs a heartbeat overrides :meth:`heartbeat`.

    Args:
        rate_hz: repeat the last command so that one goes out at least every ``1 / rate_hz`` seconds
            of ``tick`` time (None: write only on ``send``).
        heartbeat_hz: call :meth:`heartbeat` this often on ``tick`` (None: never).
        failsafe: the command written by ``close`` (Hover by default).
        envelope: the operator's speed limits: a command beyond them is clamped into them before it is
            written, and counted (``counts["clamped"]``). None: the default envelope (the shipped table's
            speeds).
    """

    name = "sink"

    def __init__(self, *, rate_hz: float | None = None, heartbeat_hz: float | None = None,
                 failsafe: VelocityCommand = HOVER_COMMAND, envelope: SpeedEnvelope | None = None) -> None:
        for nm, v in (("rate_hz", rate_hz), ("heartbeat_hz", heartbeat_hz)):
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"{type(self).__name__} {nm} must be a positive number or None, got {v!r}")
        self.rate_hz, self.heartbeat_hz, self.failsafe = rate_hz, heartbeat_hz, failsafe
        self.envelope = envelope if envelope is not None else SpeedEnvelope()
        self.last: VelocityCommand | None = None
        self._last_write_s: float | None = None
        self._last_heartbeat_s: float | None = None
        self.counts = {"command": 0, "repeat": 0, "heartbeat": 0, "failsafe": 0, "clamped": 0}
        self.closed = False

    def send(self, command: VelocityCommand, timestamp_s: float, action: int | None = None) -> None:
        """Write a new command (``action``: the id it came from, for logs; None for failsafe Hovers)."""
        if self.closed:
            raise RuntimeError(f"{self.name} sink is closed")
        within = self.envelope.clamp(command)
        if within != command:
            self.counts["clamped"] += 1
            command = within
        self.last = command
        self._emit(command, timestamp_s, "command", action)

    def tick(self, timestamp_s: float) -> None:
        """Advance the sink's clock: repeat the last command and beat the heartbeat when they are due."""
        if self.closed:
            return
        if self.heartbeat_hz is not None and (self._last_heartbeat_s is None
                                              or timestamp_s - self._last_heartbeat_s >= 1.0 / self.heartbeat_hz):
            self._last_heartbeat_s = timestamp_s
            self.counts["heartbeat"] += 1
            self.heartbeat(timestamp_s)
        if (self.rate_hz is not None and self.last is not None and self._last_write_s is not None
                and timestamp_s - self._last_write_s >= 1.0 / self.rate_hz):
            self._emit(self.last, timestamp_s, "repeat", None)

    def heartbeat(self, timestamp_s: float) -> None:
        """Hook for links that must prove the companion computer is alive (MAVLink HEARTBEAT)."""

    def close(self, timestamp_s: float | None = None) -> None:
        """Write the failsafe command once, then release the sink's resources (idempotent)."""
        if self.closed:
            return
        t = self._last_write_s if timestamp_s is None else timestamp_s
        self._emit(self.failsafe, 0.0 if t is None else t, "failsafe", None)
        self.last = self.failsafe
        self.closed = True
        self._close()

    def __enter__(self) -> Sink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "rate_hz": self.rate_hz, "heartbeat_hz": self.heartbeat_hz,
                "failsafe": self.failsafe._asdict(), "envelope": self.envelope.describe(),
                "counts": dict(self.counts)}

    def _emit(self, command: VelocityCommand, timestamp_s: float, kind: str, action: int | None) -> None:
        self.counts[kind] += 1
        self._last_write_s = timestamp_s
        self._write(command, timestamp_s, kind, action)

    def _write(self, command: VelocityCommand, timestamp_s: float, kind: str, action: int | None) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        """Release resources (files, sockets)."""
