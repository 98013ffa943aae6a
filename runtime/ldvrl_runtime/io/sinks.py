"""The sinks the runtime ships: print (a human watching), JSON lines (a log to replay), null (timing).

All three write on ``send`` only by default (no ``rate_hz``): they are logs, not a link that times
out. Each write carries its kind (``command``, ``repeat``, ``failsafe``) so a log shows the failsafe
Hover that every ``close`` ends with.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import IO, Any

from ldvrl_runtime.actions import ACTION_NAMES, SpeedEnvelope, VelocityCommand
from ldvrl_runtime.io.base import Sink
from ldvrl_runtime.io.mavlink import MavlinkSink


def _record(command: VelocityCommand, timestamp_s: float, kind: str, action: int | None) -> dict[str, Any]:
    rec: dict[str, Any] = {"t": round(float(timestamp_s), 6), "kind": kind}
    if action is not None:
        rec.update(action=int(action), action_name=ACTION_NAMES[int(action)])
    rec.update({k: round(float(v), 6) for k, v in command._asdict().items()})
    return rec


class NullSink(Sink):
    """Discards commands (counts them): for timing the tracker alone."""

    name = "null"

    def _write(self, command: VelocityCommand, timestamp_s: float, kind: str, action: int | None) -> None:
        pass


class ActionLog(NullSink):
    """Keeps the action id of every new command (not repeats or failsafes): two loops compared decision by
    decision (``bench mavlink``, the closed-loop tests)."""

    def __init__(self) -> None:
        super().__init__()
        self.actions: list[int | None] = []

    def _write(self, command: VelocityCommand, timestamp_s: float, kind: str, action: int | None) -> None:
        if kind == "command":
            self.actions.append(action)


class PrintSink(Sink):
    """One readable line per command on ``stream`` (stdout by default).

    Args:
        stream: where to print (``ldvrl-run --json`` passes stderr so stdout stays one JSON object).
        **kwargs: :class:`Sink` options.
    """

    name = "print"

    def __init__(self, stream: IO[str] | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.stream = stream

    def _write(self, command: VelocityCommand, timestamp_s: float, kind: str, action: int | None) -> None:
        label = ACTION_NAMES[action] if action is not None else kind
        f, r, u, w = command
        print(f"t={timestamp_s:9.3f}s {label:<11} forward={f:+.2f} right={r:+.2f} up={u:+.2f} "
              f"yaw_right={w:+.3f} rad/s", file=self.stream or sys.stdout)


class JsonLinesSink(Sink):
    """One JSON object per command, appended to a new file and flushed after each line.

    The file is created exclusively: an existing file is never overwritten (ValueError naming it). A
    stream of lines cannot be written atomically as one file; flushing each line means a killed run
    keeps every command it sent.

    Args:
        path: the ``.jsonl`` file to create.
        **kwargs: :class:`Sink` options.
    """

    name = "jsonl"

    def __init__(self, path: str | os.PathLike[str], **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.path = Path(path)
        try:
            self._fh: IO[str] = open(self.path, "x", encoding="utf-8")  # closed in _close
        except FileExistsError:
            raise ValueError(f"{self.path} exists: the jsonl sink never overwrites a file; "
                             f"choose a new --sink-out path") from None

    def _write(self, command: VelocityCommand, timestamp_s: float, kind: str, action: int | None) -> None:
        self._fh.write(json.dumps(_record(command, timestamp_s, kind, action)) + "\n")
        self._fh.flush()

    def _close(self) -> None:
        self._fh.close()

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "path": str(self.path)}


#: Sink names of ``ldvrl-run --sink`` (``mavlink``: :mod:`ldvrl_runtime.io.mavlink`, needs pymavlink).
SINKS = ("print", "jsonl", "null", "mavlink")


def make_sink(name: str, *, out: str | os.PathLike[str] | None = None, stream: IO[str] | None = None,
              mavlink: Any = None, speeds: Any = None, envelope: SpeedEnvelope | None = None) -> Sink:
    """A sink by name.

    Args:
        name: "print", "jsonl", "null" or "mavlink".
        out: the file of the jsonl sink (required for it, refused for the others).
        stream: the print sink's stream.
        mavlink: the mavlink sink's :class:`~ldvrl_runtime.io.mavlink_wire.MavlinkOptions` (required for it).
        speeds: the policy's :class:`~ldvrl_runtime.actions.ActionSpeeds` (the mavlink sink sends only
            their commands).
        envelope: the operator's speed limits every sink clamps commands into (default: the shipped table's).

    Raises:
        ValueError: unknown name, or ``out`` / ``mavlink`` missing or superfluous.
    """
    if name not in SINKS:
        raise ValueError(f"unknown sink {name!r}: choose one of {', '.join(SINKS)}")
    if name == "mavlink":
        if mavlink is None or speeds is None:
            raise ValueError("the mavlink sink needs its options and the policy's speeds")
        if out is not None:
            raise ValueError("--sink-out is only for the jsonl sink, not 'mavlink'")
        return MavlinkSink(mavlink, speeds, envelope)
    if name == "jsonl":
        if out is None:
            raise ValueError("the jsonl sink needs a file: add --sink-out commands.jsonl")
        return JsonLinesSink(out, envelope=envelope)
    if out is not None:
        raise ValueError(f"--sink-out is only for the jsonl sink, not {name!r}")
    return PrintSink(stream, envelope=envelope) if name == "print" else NullSink(envelope=envelope)
