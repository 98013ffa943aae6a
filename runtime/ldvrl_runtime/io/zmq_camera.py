"""The camera over ZeroMQ: ``ldvrl-bench sim serve`` publishes, ``ldvrl-run --source zmq:tcp://HOST:PORT`` reads.

Why ZeroMQ (pyzmq): one small wheel with no daemon, no router and no discovery, so a camera stream between two
processes is a ``bind`` and a ``connect`` on a TCP address the user names (``127.0.0.1`` by default; nothing is
ever multicast or broadcast); PUB/SUB carries multipart messages whose image parts are sent zero-copy from the
numpy buffers; and a REQ/REP socket beside it is the episode-control side channel with the same library. Zenoh
would bring discovery (scouting, off only by configuration) and a larger runtime for a two-process link; ROS 2
a whole installation. The runtime imports pyzmq only here and only when such a source is opened (extra
``[zmq]``).

**The message schema** (version :data:`SCHEMA_VERSION`). Every message on the PUB socket is multipart:
``[topic, header, *images]``; ``header`` is UTF-8 JSON with ``"v": 1``.

* ``ldvrl/episode_start``: ``{"episode", "env_seed", "target_id", "frame_period_s", "info"}`` (as
  :class:`~ldvrl_runtime.io.base.EpisodeStart`).
* ``ldvrl/frame``: ``{"seq", "timestamp_s", "decide", "channels": [{"kind", "dtype", "shape"}, ...]}`` and one
  part per channel, its raw C-order little-endian bytes: ``depth`` float32 (H, W) planar metres, ``rgb`` uint8
  (H, W, 3), ``segmentation`` int32 (H, W) body ids. ``seq`` counts frames from 0 (a gap is a dropped frame);
  ``timestamp_s`` is the source clock (the vehicle's time since boot, as the set-points' ``time_boot_ms``);
  ``decide`` marks the frame after which a set-point is due.
* ``ldvrl/episode_end``: ``{"episode", "outcome", "success", "length", "info"}``.
* ``ldvrl/stream_end``: ``{"reason"}``: the publisher is done; the source ends.

**Episode control** (REQ/REP, JSON both ways): ``{"op": "status"}`` -> ``{"ok": true, "episode", "env_seed",
"step", "mode", ...}``; ``{"op": "reset", "seed": N}`` (seed optional) -> the running episode ends with outcome
``"reset"`` and the next one starts on seed N (or the next planned seed); ``{"op": "stop"}`` -> the publisher
ends after the running episode. Anything else -> ``{"ok": false, "error": "..."}``.
"""

from __future__ import annotations

import json
import re
import sys
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io.base import EpisodeEnd, EpisodeStart, Event, Frame
from ldvrl_runtime.io.mavlink_wire import valid_host

SCHEMA_VERSION = 1
TOPICS = {"start": b"ldvrl/episode_start", "frame": b"ldvrl/frame", "end": b"ldvrl/episode_end",
          "stream_end": b"ldvrl/stream_end"}
#: dtype of each channel on the wire.
CHANNEL_DTYPES = {"depth": "<f4", "rgb": "|u1", "segmentation": "<i4"}
DEFAULT_CAMERA = "tcp://127.0.0.1:5570"
DEFAULT_CONTROL = "tcp://127.0.0.1:5571"
SOURCE_PREFIX = "zmq:"
_ENDPOINT = re.compile(r"^tcp://([^:/]+):([0-9]{1,5})$")


def check_endpoint(endpoint: str, *, what: str = "ZeroMQ endpoint") -> str:
    """``endpoint`` if it is ``tcp://HOST:PORT`` (HOST an IPv4 address or a host name, PORT 1-65535).

    Raises:
        ValueError: one line naming it and the valid form.
    """
    m = _ENDPOINT.match(endpoint) if isinstance(endpoint, str) else None
    if m is None or not valid_host(m.group(1)) or not 1 <= int(m.group(2)) <= 65535:
        raise ValueError(f"{what} {endpoint!r} is not tcp://HOST:PORT (HOST an IPv4 address or a host name, "
                         f"PORT 1-65535), e.g. {DEFAULT_CAMERA}")
    return endpoint


def require_zmq() -> Any:
    try:
        import zmq
    except ImportError:
        raise ValueError("the ZeroMQ camera needs pyzmq, which is not installed: pip install 'ldvrl-bench[zmq]'") \
            from None
    return zmq


def bound_socket(kind: int, endpoint: str, *, what: str, linger_ms: int) -> Any:
    """A ZeroMQ socket of ``kind`` bound to ``endpoint`` (checked first); ValueError naming the option when the
    endpoint is invalid or cannot be bound (in use, not this machine's address)."""
    zmq = require_zmq()
    endpoint = check_endpoint(endpoint, what=what)
    sock = zmq.Context.instance().socket(kind)
    sock.setsockopt(zmq.LINGER, linger_ms)
    try:
        sock.bind(endpoint)
    except zmq.ZMQError as exc:
        sock.close(0)
        raise ValueError(f"{what} {endpoint!r} cannot be bound: {exc}") from None
    return sock


def encode_event(event: Event | None, seq: int = 0) -> list[bytes | memoryview]:
    """The multipart message of one event (None: the stream's end), per the module's schema."""
    def header(d: dict[str, Any]) -> bytes:
        return json.dumps({"v": SCHEMA_VERSION, **d}, default=_jsonable).encode()

    if event is None:
        return [TOPICS["stream_end"], header({"reason": "done"})]
    if isinstance(event, EpisodeStart):
        return [TOPICS["start"], header({"episode": event.episode, "env_seed": event.env_seed,
                                         "target_id": event.target_id, "frame_period_s": event.frame_period_s,
                                         "info": event.info})]
    if isinstance(event, EpisodeEnd):
        return [TOPICS["end"], header({"episode": event.episode, "outcome": event.outcome, "success": event.success,
                                       "length": event.length, "info": event.info})]
    channels, parts = [], []
    for kind in CHANNEL_DTYPES:
        img = event.channel(kind)
        if img is None:
            continue
        a = np.ascontiguousarray(img, dtype=np.dtype(CHANNEL_DTYPES[kind]))
        channels.append({"kind": kind, "dtype": CHANNEL_DTYPES[kind], "shape": list(a.shape)})
        parts.append(a.data.cast("B"))
    return [TOPICS["frame"], header({"seq": seq, "timestamp_s": event.timestamp_s, "decide": event.decide,
                                     "channels": channels}), *parts]


def decode_event(parts: list[bytes]) -> tuple[Event | None, dict[str, Any]]:
    """(the event, its header) of a multipart message; the event is None for ``stream_end``.

    Raises:
        ValueError: an unknown topic, another schema version, or image parts that do not match the header.
    """
    if len(parts) < 2:
        raise ValueError(f"a message has a topic and a header; got {len(parts)} part(s)")
    topic, head = bytes(parts[0]), json.loads(bytes(parts[1]))
    if head.get("v") != SCHEMA_VERSION:
        raise ValueError(f"schema version {head.get('v')!r}; this runtime reads version {SCHEMA_VERSION}")
    if topic == TOPICS["stream_end"]:
        return None, head
    if topic == TOPICS["start"]:
        return EpisodeStart(int(head["episode"]), env_seed=head["env_seed"], target_id=head["target_id"],
                            frame_period_s=float(head["frame_period_s"]), info=head.get("info") or {}), head
    if topic == TOPICS["end"]:
        return EpisodeEnd(int(head["episode"]), outcome=head["outcome"], success=head["success"],
                          length=int(head["length"]), info=head.get("info") or {}), head
    if topic != TOPICS["frame"]:
        raise ValueError(f"unknown topic {topic!r}")
    chans = head["channels"]
    if len(chans) != len(parts) - 2:
        raise ValueError(f"the header names {len(chans)} image(s), the message holds {len(parts) - 2}")
    images: dict[str, np.ndarray] = {}
    for c, buf in zip(chans, parts[2:], strict=True):
        if c["kind"] not in CHANNEL_DTYPES or c["dtype"] != CHANNEL_DTYPES[c["kind"]]:
            raise ValueError(f"channel {c['kind']!r} as {c['dtype']!r}: the schema has "
                             f"{', '.join(f'{k} {v}' for k, v in CHANNEL_DTYPES.items())}")
        a = np.frombuffer(buf, dtype=np.dtype(c["dtype"]))
        if a.size != int(np.prod(c["shape"])):
            raise ValueError(f"channel {c['kind']!r}: {a.size} values for shape {c['shape']}")
        images[c["kind"]] = a.reshape(c["shape"])
    return Frame(timestamp_s=float(head["timestamp_s"]), depth_m=images.get("depth"), rgb=images.get("rgb"),
                 seg=images.get("segmentation"), decide=bool(head["decide"])), head


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"{type(v).__name__} is not JSON")


class CameraPublisher:
    """The publishing end (``sim serve``): a PUB socket bound to ``endpoint``; :meth:`publish` sends one event.

    Raises:
        ValueError: a bad endpoint, pyzmq missing, or an address already in use (named).
    """

    def __init__(self, endpoint: str = DEFAULT_CAMERA) -> None:
        zmq = require_zmq()
        self.endpoint = check_endpoint(endpoint, what="--camera")
        self._ctx = zmq.Context.instance()
        self._sock = bound_socket(zmq.PUB, self.endpoint, what="--camera", linger_ms=500)
        self.seq = 0
        self.counts = {"frames": 0, "episodes_started": 0, "episodes_ended": 0}

    def publish(self, event: Event | None) -> None:
        """Send ``event`` (None: the stream's end)."""
        if isinstance(event, Frame):
            self._sock.send_multipart(encode_event(event, self.seq), copy=False)
            self.seq += 1
            self.counts["frames"] += 1
            return
        self._sock.send_multipart(encode_event(event))
        if isinstance(event, EpisodeStart):
            self.counts["episodes_started"] += 1
        elif isinstance(event, EpisodeEnd):
            self.counts["episodes_ended"] += 1

    def describe(self) -> dict[str, Any]:
        return {"transport": "zeromq", "endpoint": self.endpoint, "schema_version": SCHEMA_VERSION,
                "counts": dict(self.counts)}

    def close(self) -> None:
        self._sock.close()


class ZmqCameraSource:
    """``ldvrl-run --source zmq:tcp://HOST:PORT``: the events a :class:`CameraPublisher` sends, as a Source.

    Frames before the first ``episode_start`` are skipped (a subscriber that joined mid-episode); frames whose
    images do not have the model's frame size are refused. The stream ends at ``stream_end``, or when no message
    came for ``idle_timeout_s`` (said once on stderr: the publisher went away).

    Args:
        endpoint: ``zmq:tcp://HOST:PORT`` or ``tcp://HOST:PORT``.
        spec: the model's frame layout (the images' size is checked against it).
        idle_timeout_s: end the stream after this long without a message.
        episodes: end after this many episodes (None: when the publisher ends).

    Raises:
        ValueError: a bad endpoint, pyzmq missing.
    """

    name = "zmq"
    channels = ("depth", "rgb", "segmentation")
    has_outcomes = True
    #: The outcomes are the publisher's (``sim serve``'s world), sent over the stream: not a recording's.
    outcomes_from = "stream"

    def __init__(self, endpoint: str, spec: FrameSpec, *, idle_timeout_s: float = 10.0,
                 episodes: int | None = None, log: Any = sys.stderr) -> None:
        zmq = require_zmq()
        self._zmq = zmq
        addr = endpoint[len(SOURCE_PREFIX):] if endpoint.startswith(SOURCE_PREFIX) else endpoint
        self.endpoint = check_endpoint(addr, what="--source zmq:")
        if not (np.isfinite(idle_timeout_s) and idle_timeout_s > 0):
            raise ValueError(f"idle_timeout_s must be a positive number of seconds, got {idle_timeout_s!r}")
        self.spec, self.idle_timeout_s, self.episodes, self.log = spec, idle_timeout_s, episodes, log
        self._sock = zmq.Context.instance().socket(zmq.SUB)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.SUBSCRIBE, b"ldvrl/")
        self._sock.connect(self.endpoint)  # connect returns at once; the subscription reaches the publisher soon
        self.counts = {"frames": 0, "missed_frames": 0, "skipped_before_start": 0, "episodes": 0}
        self.ended_by: str | None = None

    def __iter__(self) -> Iterator[Event]:
        poller = self._zmq.Poller()
        poller.register(self._sock, self._zmq.POLLIN)
        started, last_seq = False, None
        try:
            while True:
                if not poller.poll(int(self.idle_timeout_s * 1000)):
                    self.ended_by = "idle_timeout"
                    if self.log is not None:
                        print(f"zmq source: no message from {self.endpoint} for {self.idle_timeout_s:g} s: "
                              f"the stream ends", file=self.log)
                    return
                event, head = decode_event(self._sock.recv_multipart(copy=True))
                if event is None:
                    self.ended_by = "stream_end"
                    return
                if isinstance(event, EpisodeStart):
                    started = True
                elif not started:
                    self.counts["skipped_before_start"] += 1
                    continue
                if isinstance(event, Frame):
                    self._check(event)
                    seq = int(head["seq"])
                    if last_seq is not None and seq > last_seq + 1:
                        self.counts["missed_frames"] += seq - last_seq - 1
                    last_seq = seq
                    self.counts["frames"] += 1
                yield event
                if isinstance(event, EpisodeEnd):
                    self.counts["episodes"] += 1
                    if self.episodes is not None and self.counts["episodes"] >= self.episodes:
                        self.ended_by = "episodes"
                        return
        finally:
            self._sock.close()

    def _check(self, frame: Frame) -> None:
        want = (self.spec.height, self.spec.width)
        for kind in ("depth", "segmentation"):
            img = frame.channel(kind)
            if img is not None and img.shape[:2] != want:
                raise ValueError(f"zmq source {self.endpoint}: {kind} frames are {img.shape[1]}x{img.shape[0]}, "
                                 f"the model reads {want[1]}x{want[0]} (start sim serve with the model's spec)")

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "endpoint": self.endpoint, "schema_version": SCHEMA_VERSION,
                "idle_timeout_s": self.idle_timeout_s, "counts": dict(self.counts), "ended_by": self.ended_by,
                "received_s": time.time()}


def control_request(endpoint: str, request: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
    """One episode-control request to ``sim serve``'s REP socket and its answer.

    Raises:
        ValueError: a bad endpoint, pyzmq missing, or no answer within ``timeout_s``.
    """
    zmq = require_zmq()
    check_endpoint(endpoint, what="--control")
    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    try:
        sock.connect(endpoint)
        sock.send_json(request)
        if not sock.poll(int(timeout_s * 1000)):
            raise ValueError(f"no answer from {endpoint} within {timeout_s:g} s (is sim serve running?)")
        return dict(sock.recv_json())
    finally:
        sock.close()
