"""Flight recordings a robotics viewer opens: one MCAP file of a flight, in Foxglove's well-known schemas.

``ldvrl-run --record FLIGHT.mcap`` and ``ldvrl-bench sim serve --record FLIGHT.mcap`` write it with
:class:`FlightRecorder`; :func:`mcap_summary` reads one back (``ldvrl-bench dataset mcap-info``, the tests).
Foxglove opens it with images, a 3D scene and plots; any MCAP reader reads it.

**Encoding.** Every channel is JSON (``message_encoding`` ``json``) with a ``jsonschema`` schema, written with
the ``mcap`` package (pure Python, extra ``[foxglove]``, imported only when a recording is opened). Why JSON
and not Protobuf or the ``foxglove-sdk`` package: ``mcap`` is one 22 kB wheel with no compiled code of its own,
which a companion computer can carry beside the runtime's numpy / OpenCV / ONNX Runtime; Foxglove reads its
well-known schemas in JSON by schema name (images as base64 strings, the schema's ``contentEncoding``), and the
zstd chunks take most of base64's third back. Each schema here is the subset of Foxglove's schema of that
name (``schemas/jsonschema/NAME.json`` in foxglove-sdk) whose fields the recorder writes, all of them filled.

**Channels** (:data:`TOPICS`; a channel exists once it has a message, so a depth-only camera has no RGB
channel, and ``sim serve``, which runs no tracker, has no decision channel):

* ``/camera/depth`` ``foxglove.RawImage``: every depth frame, ``32FC1`` planar metres (set the Image panel's
  value range to 0 .. the model's ``max_depth_m``, 20 m, to see it);
* ``/camera/rgb`` ``foxglove.RawImage``: every colour frame, ``rgb8``;
* ``/camera/annotations`` ``foxglove.ImageAnnotations``: at each decision, the target's box (a closed
  line; none when the target is not seen) and the action's name, on the decide frame's time;
* ``/tracker/decision`` ``ldvrl.Decision``: at each decision, the action id and name, why (``policy`` or the
  failsafe's reason), the 8 Q-values (plot ``/tracker/decision.q_values[6]``), the box;
* ``/vehicle/setpoint`` ``ldvrl.VelocitySetpoint``: the body-frame velocity set-point of each decision, as
  the sink sent it (clamped into the speed envelope); in ``sim serve`` the set-point the vehicle flew;
* ``/vehicle/pose``, ``/target/pose`` ``foxglove.PoseInFrame`` and ``/scene`` ``foxglove.SceneUpdate`` (a
  cube for each): in frame ``world`` (the simulator's: x, y horizontal, z up), at each decision, when the
  source reports poses (the simulator's sources; a camera or a stream does not);
* ``/episode`` ``ldvrl.EpisodeEvent``: each episode's start (env seed) and end (outcome, success, length).

**Time.** A message's ``log_time`` (and the ``timestamp`` in it) is the recording's start on the wall clock
(``time.time_ns()`` when the file was opened) plus the frame's time on the source's clock: the simulator's sim
time (lock-step runs faster than real time), ``sim serve``'s vehicle time since boot, a bag's stamps. A
source whose clock restarts at each episode (``--source sim``) has each episode placed 1 s
(:data:`EPISODE_GAP_NS`) after the previous one's last message, so log times never go back; within an episode
frames are the camera period apart (0.1 s). ``publish_time`` is the wall clock when the message was written.
A decision, its set-point, box and poses carry the decide frame's time; an episode's start event the time of
its first frame, its end event that of its last.

**The file.** Refused if it exists (no ``--force``: a flight is not replaced by accident). It is written as
a hidden temporary sibling (``.NAME.tmpPID``) and renamed into place when the recorder closes, however the run
ended (a finished flight, Ctrl-C, a lost link: what was flown is kept, and the file's ``ldvrl`` metadata
record says how it ended); so a process killed outright (SIGKILL, power) leaves no file under the name, only
the hidden temporary one, never half a recording.
"""

from __future__ import annotations

import base64
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import ldvrl_runtime
from ldvrl_runtime.actions import ACTION_NAMES, VelocityCommand
from ldvrl_runtime.fileio import atomic_open, check_new_file
from ldvrl_runtime.io.base import EpisodeEnd, EpisodeStart, Event, Frame

__all__ = ["EPISODE_GAP_NS", "FOXGLOVE_INSTALL", "SCHEMAS", "TOPICS", "FlightRecorder", "check_record_path",
           "mcap_summary", "require_mcap"]

FOXGLOVE_INSTALL = "pip install 'ldvrl-bench[foxglove]'"
#: Where a source whose clock restarts puts the next episode: this long after the previous one's last message.
EPISODE_GAP_NS = 1_000_000_000
WORLD_FRAME, CAMERA_FRAME = "world", "camera"


def _obj(title: str | None, props: dict[str, Any], description: str | None = None) -> dict[str, Any]:
    d: dict[str, Any] = {"type": "object", "properties": props, "required": list(props)}
    if title:
        d["title"] = title
    if description:
        d["description"] = description
    return d


_NUM, _INT, _STR, _BOOL = {"type": "number"}, {"type": "integer"}, {"type": "string"}, {"type": "boolean"}
_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                           "nsec": {"type": "integer", "minimum": 0,
                                                                    "maximum": 999_999_999}}}
_VEC3 = _obj("foxglove.Vector3", {"x": _NUM, "y": _NUM, "z": _NUM})
_QUAT = _obj("foxglove.Quaternion", {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM})
_POSE = _obj("foxglove.Pose", {"position": _VEC3, "orientation": _QUAT})
_COLOR = _obj("foxglove.Color", {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM})
_POINT2 = _obj("foxglove.Point2", {"x": _NUM, "y": _NUM})
_KV = _obj("foxglove.KeyValuePair", {"key": _STR, "value": _STR})


def _array(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


_ANNOTATION_POINTS = _obj("foxglove.PointsAnnotation", {
    "timestamp": _TIME, "type": {"type": "integer", "description": "2: LINE_LOOP (a closed polygon)"},
    "points": _array(_POINT2), "outline_color": _COLOR, "outline_colors": _array(_COLOR), "fill_color": _COLOR,
    "thickness": _NUM})
_ANNOTATION_TEXT = _obj("foxglove.TextAnnotation", {
    "timestamp": _TIME, "position": _POINT2, "text": _STR, "font_size": _NUM, "text_color": _COLOR,
    "background_color": _COLOR})
_CUBE = _obj("foxglove.CubePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR})
_ENTITY_LISTS = ("arrows", "spheres", "cylinders", "lines", "triangles", "texts", "models")
_ENTITY = _obj("foxglove.SceneEntity", {
    "timestamp": _TIME, "frame_id": _STR, "id": _STR,
    "lifetime": {"type": "object", "title": "duration", "properties": {"sec": _INT, "nsec": _INT}},
    "frame_locked": _BOOL, "metadata": _array(_KV), "cubes": _array(_CUBE),
    **{k: {"type": "array", "description": "not written (always empty)"} for k in _ENTITY_LISTS}})
_SUBSET = ("the fields of Foxglove's schema of this name that ldvrl writes (the full schema: "
           "foxglove-sdk, schemas/jsonschema/{}.json)")

#: Each channel's schema (JSON Schema, ``jsonschema`` encoding) by schema name.
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.RawImage": _obj("foxglove.RawImage", {
        "timestamp": _TIME, "frame_id": _STR, "width": _INT, "height": _INT,
        "encoding": {"type": "string", "description": "32FC1 (depth, metres) or rgb8"},
        "step": _INT, "data": {"type": "string", "contentEncoding": "base64"}}, "A raw image"),
    "foxglove.ImageAnnotations": _obj("foxglove.ImageAnnotations", {
        "circles": {"type": "array", "description": "not written (always empty)"},
        "points": _array(_ANNOTATION_POINTS), "texts": _array(_ANNOTATION_TEXT)}, "Image annotations"),
    "foxglove.PoseInFrame": _obj("foxglove.PoseInFrame", {"timestamp": _TIME, "frame_id": _STR, "pose": _POSE},
                                 "A timestamped pose in a frame"),
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", {
        "deletions": {"type": "array", "description": "not written (always empty)"},
        "entities": _array(_ENTITY)}, "Scene entities to add or replace"),
    "ldvrl.Decision": _obj("ldvrl.Decision", {
        "timestamp": _TIME, "episode": _INT, "action": _INT, "action_name": _STR,
        "reason": {"type": "string", "description": "policy, or the failsafe that hovered (no_frame_hover, "
                   "target_lost_hover, policy_error, nonfinite_q, detector_error)"},
        "q_values": {"type": "array", "items": _NUM, "description": "one per action id (empty: no policy ran)"},
        "q_max": {"type": ["number", "null"]}, "target_visible": _BOOL,
        "box": {"type": "array", "items": _NUM, "description": "x1, y1, x2, y2 pixel edges (empty: not seen)"}},
        "One decision of the tracker (ldvrl_runtime.pipeline.Decision)"),
    "ldvrl.VelocitySetpoint": _obj("ldvrl.VelocitySetpoint", {
        "timestamp": _TIME, "episode": _INT, "forward_mps": _NUM, "right_mps": _NUM, "up_mps": _NUM,
        "yaw_right_rad_s": _NUM,
        "source": {"type": "string", "description": "sink (what ldvrl-run sent) or vehicle (what sim serve flew)"}},
        "A body-frame velocity set-point (ldvrl_runtime.actions.VelocityCommand; on MAVLink vz = -up)"),
    "ldvrl.EpisodeEvent": _obj("ldvrl.EpisodeEvent", {
        "timestamp": _TIME, "event": {"type": "string", "enum": ["start", "end"]}, "episode": _INT,
        "env_seed": {"type": ["integer", "null"]}, "outcome": {"type": ["string", "null"]},
        "success": {"type": ["boolean", "null"]}, "length": {"type": ["integer", "null"]}},
        "An episode's start or end"),
}
for _name in ("foxglove.RawImage", "foxglove.ImageAnnotations", "foxglove.PoseInFrame", "foxglove.SceneUpdate"):
    SCHEMAS[_name]["$comment"] = _SUBSET.format(_name.split(".", 1)[1])

#: Each channel: topic -> (schema name, what it holds).
TOPICS: dict[str, tuple[str, str]] = {
    "/camera/depth": ("foxglove.RawImage", "every depth frame, 32FC1 planar metres"),
    "/camera/rgb": ("foxglove.RawImage", "every colour frame, rgb8"),
    "/camera/annotations": ("foxglove.ImageAnnotations", "the target's box and the action, per decision"),
    "/tracker/decision": ("ldvrl.Decision", "action, reason, Q-values, box, per decision"),
    "/vehicle/setpoint": ("ldvrl.VelocitySetpoint", "the body-frame velocity set-point, per decision"),
    "/vehicle/pose": ("foxglove.PoseInFrame", "the vehicle's pose in frame world, per decision"),
    "/target/pose": ("foxglove.PoseInFrame", "the target's pose in frame world, per decision"),
    "/scene": ("foxglove.SceneUpdate", "a cube each for vehicle and target, per decision"),
    "/episode": ("ldvrl.EpisodeEvent", "episode start and end (env seed, outcome)"),
}


def require_mcap() -> Any:
    """The mcap package's writer and reader modules (lazy: the optional extra), or ValueError naming it."""
    try:
        from mcap import reader, writer
    except ImportError:
        raise ValueError(f"MCAP flight recordings need the mcap package, which is not installed: "
                         f"{FOXGLOVE_INSTALL}") from None
    return writer, reader


def check_record_path(path: str | os.PathLike[str], *, option: str = "--record") -> Path:
    """``path`` if it names a new ``.mcap`` file in a writable folder (call it before the work).

    Raises:
        ValueError: another suffix, an existing file or folder, an unwritable folder (one line, naming it).
    """
    p = Path(path)
    if p.suffix.lower() != ".mcap":
        raise ValueError(f"{option} {p}: a flight recording is an .mcap file (Foxglove), e.g. flight.mcap; "
                         f"a replayable ROS 2 bag of the simulator is `ldvrl-bench dataset bag`")
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option} {p} exists; a recording is never overwritten: name a new file")
    return check_new_file(p, force=False, option=option)


def _stamp(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _quat_z(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


#: The size (m) and colour of each body's cube in ``/scene``.
_BODIES = {"vehicle": ((0.6, 0.6, 0.2), _color(0.1, 0.4, 1.0)), "target": ((0.8, 0.8, 1.6), _color(1.0, 0.3, 0.1))}


class FlightRecorder:
    """Write one flight as MCAP (module docstring: channels, time, the file); a context manager.

    Args:
        out: the new ``.mcap`` file (:func:`check_record_path`).
        poses: ``() -> {"vehicle": (xyz, yaw_rad), "target": (xyz, yaw_rad | None)} | None``: the poses at the
            newest frame (a simulator source's ``poses``); None: no pose channels.
        info: strings for the file's ``ldvrl`` metadata record (model, source...).

    Usage::

        with FlightRecorder("flight.mcap", poses=getattr(source, "poses", None)) as rec:
            rec.event(event)                # every source event, in order
            rec.decision(decision, sent)    # after each decision: the Decision and the command the sink sent

    Raises:
        ValueError: a bad ``out`` (suffix, exists), or the mcap package missing.
    """

    def __init__(self, out: str | os.PathLike[str], *, poses: Callable[[], Any] | None = None,
                 info: dict[str, Any] | None = None) -> None:
        self._writer_mod, _ = require_mcap()
        self.out = check_record_path(out)
        self._poses = poses
        self._info = {k: str(v) for k, v in (info or {}).items()}
        self.counts: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._start_ns = 0
        self._offset_ns = 0
        self._last_ns: int | None = None
        self._frame_ns: int | None = None
        self._pending_start: EpisodeStart | None = None
        self._episode: int | None = None
        self._writer: Any = None
        self._file_ctx: Any = None

    # -- the file ---------------------------------------------------------------------------------------
    def __enter__(self) -> FlightRecorder:
        self._file_ctx = atomic_open(self.out, "wb")
        fh = self._file_ctx.__enter__()
        w = self._writer_mod
        self._writer = w.Writer(fh, compression=w.CompressionType.ZSTD)
        self._writer.start(profile="", library=f"ldvrl_runtime {ldvrl_runtime.__version__} (mcap-python)")
        self._start_ns = time.time_ns()
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        ended = "complete" if exc_type is None else (
            "interrupted" if isinstance(exc, (KeyboardInterrupt, SystemExit)) else f"error: {exc_type.__name__}")
        try:
            self._writer.add_metadata("ldvrl", {
                **self._info, "recorder": f"ldvrl_runtime {ldvrl_runtime.__version__}", "ended": ended,
                "log_time": "wall clock at the recording's start + the source clock (an episode whose clock "
                            "restarts: 1 s after the previous one's last message)"})
            self._writer.finish()
        except BaseException as failure:  # the writer itself broke (a full disk): no file under the name
            self._file_ctx.__exit__(type(failure), failure, failure.__traceback__)
            raise
        self._file_ctx.__exit__(None, None, None)  # a clean close: the finished file replaces the temporary

    def describe(self) -> dict[str, Any]:
        return {"path": str(self.out), "format": "mcap (foxglove schemas, json)", "messages": dict(self.counts)}

    # -- writing --------------------------------------------------------------------------------------
    def _write(self, topic: str, log_ns: int, msg: dict[str, Any]) -> None:
        cid = self._channels.get(topic)
        if cid is None:
            schema = TOPICS[topic][0]
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._schemas[schema] = self._writer.register_schema(
                    schema, "jsonschema", json.dumps(SCHEMAS[schema]).encode())
            cid = self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        data = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()
        self._writer.add_message(cid, log_time=log_ns, data=data, publish_time=time.time_ns(),
                                 sequence=self.counts.get(topic, 0))
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self._last_ns = log_ns if self._last_ns is None else max(self._last_ns, log_ns)

    def event(self, ev: Event) -> None:
        """One source event: frames' images, episode start / end, and at a decide frame the poses."""
        if isinstance(ev, EpisodeStart):
            self._pending_start, self._episode = ev, ev.episode
        elif isinstance(ev, Frame):
            self._frame(ev)
        elif isinstance(ev, EpisodeEnd):
            self._pending_start = None
            t = self._last_ns if self._last_ns is not None else self._start_ns
            self._write("/episode", t, {"timestamp": _stamp(t), "event": "end", "episode": ev.episode,
                                        "env_seed": ev.info.get("env_seed"), "outcome": ev.outcome,
                                        "success": ev.success, "length": ev.length})

    def _frame(self, f: Frame) -> None:
        t_ns = round(float(f.timestamp_s) * 1e9)
        if self._pending_start is not None:  # an episode's first frame: its clock may have restarted
            if self._last_ns is not None and self._start_ns + self._offset_ns + t_ns <= self._last_ns:
                self._offset_ns = self._last_ns + EPISODE_GAP_NS - self._start_ns - t_ns
            log_ns = self._start_ns + self._offset_ns + t_ns
            s = self._pending_start
            self._pending_start = None
            self._write("/episode", log_ns, {"timestamp": _stamp(log_ns), "event": "start", "episode": s.episode,
                                             "env_seed": s.env_seed, "outcome": None, "success": None,
                                             "length": None})
        log_ns = self._start_ns + self._offset_ns + t_ns
        self._frame_ns = log_ns
        if f.depth_m is not None:
            self._image("/camera/depth", log_ns, np.asarray(f.depth_m, dtype="<f4"), "32FC1")
        if f.rgb is not None:
            self._image("/camera/rgb", log_ns, np.asarray(f.rgb, dtype=np.uint8), "rgb8")
        if f.decide and self._poses is not None:
            poses = self._poses()
            if poses:
                self._write_poses(log_ns, poses)

    def _image(self, topic: str, log_ns: int, px: np.ndarray, encoding: str) -> None:
        px = np.ascontiguousarray(px)
        self._write(topic, log_ns, {"timestamp": _stamp(log_ns), "frame_id": CAMERA_FRAME, "width": px.shape[1],
                                    "height": px.shape[0], "encoding": encoding, "step": px.strides[0],
                                    "data": base64.b64encode(px.tobytes()).decode("ascii")})

    def _write_poses(self, log_ns: int, poses: dict[str, Any]) -> None:
        stamp = _stamp(log_ns)
        entities = []
        for body in ("vehicle", "target"):
            if poses.get(body) is None:
                continue
            xyz, yaw = poses[body]
            pose = {"position": {"x": float(xyz[0]), "y": float(xyz[1]), "z": float(xyz[2])},
                    "orientation": _quat_z(0.0 if yaw is None else float(yaw))}
            self._write(f"/{body}/pose", log_ns, {"timestamp": stamp, "frame_id": WORLD_FRAME, "pose": pose})
            size, color = _BODIES[body]
            centre = dict(pose, position={**pose["position"], "z": pose["position"]["z"] + (
                size[2] / 2.0 if body == "target" else 0.0)})  # the target stands on the ground
            entities.append({"timestamp": stamp, "frame_id": WORLD_FRAME, "id": body, "lifetime": {"sec": 0, "nsec": 0},
                             "frame_locked": False, "metadata": [],
                             "cubes": [{"pose": centre, "size": dict(zip("xyz", size, strict=True)), "color": color}],
                             **{k: [] for k in _ENTITY_LISTS}})
        if entities:
            self._write("/scene", log_ns, {"deletions": [], "entities": entities})

    def decide_time_ns(self) -> int:
        """The log time of the newest frame (what a decision, or a set-point decided on it, carries)."""
        return self._frame_ns if self._frame_ns is not None else (self._last_ns or self._start_ns)

    def decision(self, d: Any, sent: VelocityCommand | None) -> None:
        """One decision (a :class:`~ldvrl_runtime.pipeline.Decision`) and the command the sink sent for it, on
        the decide frame's time: ``/tracker/decision``, ``/camera/annotations``, ``/vehicle/setpoint``."""
        t = self.decide_time_ns()
        stamp = _stamp(t)
        box = [float(v) for v in np.asarray(d.box, dtype=np.float64)]
        visible = not all(v < 0 for v in box)
        q = [] if d.q_values is None else [float(v) for v in np.asarray(d.q_values, dtype=np.float64).ravel()]
        q_ok = all(math.isfinite(v) for v in q)
        name = ACTION_NAMES[int(d.action)]
        self._write("/tracker/decision", t, {
            "timestamp": stamp, "episode": self._episode if self._episode is not None else -1, "action": int(d.action),
            "action_name": name, "reason": str(d.reason), "q_values": q if q_ok else [],
            "q_max": max(q) if q and q_ok else None, "target_visible": visible, "box": box if visible else []})
        self.box(t, box if visible else None, f"{name} ({d.reason})" if d.reason != "policy" else name)
        if sent is not None:
            self.setpoint(t, sent, "sink")

    def box(self, log_ns: int, box: list[float] | None, label: str) -> None:
        """``/camera/annotations``: the box (x1, y1, x2, y2 pixel edges; None: not seen) and a label."""
        stamp = _stamp(log_ns)
        points = []
        if box is not None:
            x1, y1, x2, y2 = box
            points.append({"timestamp": stamp, "type": 2, "thickness": 1.0,
                           "points": [{"x": x1, "y": y1}, {"x": x2, "y": y1}, {"x": x2, "y": y2}, {"x": x1, "y": y2}],
                           "outline_color": _color(0.0, 1.0, 0.2), "outline_colors": [],
                           "fill_color": _color(0.0, 0.0, 0.0, 0.0)})
        self._write("/camera/annotations", log_ns, {
            "circles": [], "points": points,
            "texts": [{"timestamp": stamp, "position": {"x": 2.0, "y": 10.0}, "text": label, "font_size": 8.0,
                       "text_color": _color(1.0, 1.0, 1.0), "background_color": _color(0.0, 0.0, 0.0, 0.6)}]})

    def setpoint(self, log_ns: int, command: VelocityCommand, source: str) -> None:
        """``/vehicle/setpoint``: a body-frame velocity set-point (``source``: "sink" or "vehicle")."""
        c = VelocityCommand(*(float(v) for v in command))
        self._write("/vehicle/setpoint", log_ns, {
            "timestamp": _stamp(log_ns), "episode": self._episode if self._episode is not None else -1,
            "forward_mps": c.forward, "right_mps": c.right, "up_mps": c.up, "yaw_right_rad_s": c.yaw_right,
            "source": source})


def mcap_summary(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What an MCAP file holds, from its summary section: each channel's topic, schema, encodings and message
    count, the log-time span, its metadata records (``ldvrl``: how the recording ended) and, for a flight
    recording, its episodes (the ``/episode`` end events: episode, env seed, outcome, success, length).

    Raises:
        ValueError: not a file, not MCAP, or an MCAP without a summary (one line naming the file).
    """
    _, reader_mod = require_mcap()
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p} is not a file (give an .mcap recording)")
    with open(p, "rb") as fh:
        if fh.read(8) != b"\x89MCAP0\r\n":
            raise ValueError(f"{p} is not an MCAP file (no MCAP magic at its start)")
        fh.seek(0)
        reader = reader_mod.make_reader(fh)
        try:
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            episodes = [json.loads(msg.data) for schema, _, msg in reader.iter_messages(topics=["/episode"])
                        if schema is not None and schema.name == "ldvrl.EpisodeEvent"]
        except Exception as exc:  # the library's own errors for a damaged file
            raise ValueError(f"{p} is not a readable MCAP file ({type(exc).__name__}: {exc})") from None
    if summary is None or summary.statistics is None:
        raise ValueError(f"{p} has no MCAP summary (an unfinished file?)")
    stats = summary.statistics
    channels = []
    for cid, ch in sorted(summary.channels.items(), key=lambda kv: kv[1].topic):
        schema = summary.schemas.get(ch.schema_id)
        channels.append({"topic": ch.topic, "schema": schema.name if schema else None,
                         "schema_encoding": schema.encoding if schema else None,
                         "message_encoding": ch.message_encoding,
                         "messages": int(stats.channel_message_counts.get(cid, 0))})
    return {"file": p.name, "bytes": p.stat().st_size, "messages": int(stats.message_count),
            "duration_s": round((stats.message_end_time - stats.message_start_time) / 1e9, 6),
            "channels": channels, "metadata": metadata,
            "episodes": [{k: e.get(k) for k in ("episode", "env_seed", "outcome", "success", "length")}
                         for e in episodes if e.get("event") == "end"]}
