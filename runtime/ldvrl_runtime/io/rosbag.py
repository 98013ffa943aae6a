"""ROS 2 bags (a bag folder with metadata.yaml, or a bare ``.mcap`` / ``.db3`` file) as tracker sources.

Read and written with ``rosbags`` (pure Python, no ROS install), an optional extra: without it a bag is
refused with one line naming ``pip install 'ldvrl-bench[ros]'``. The shared rules (encodings, no-reading
-> 0 m, fitting to the frame spec, the 0.1 s frame grid and the decision every fifth slot) are
:mod:`ldvrl_runtime.io.sensor`'s.

**Topics.** Image topics are ``sensor_msgs/msg/Image``; each one's kind comes from the encoding of its
first message (16UC1 / 32FC1: depth, rgb8 / bgr8: rgb, mono16: segmentation). The source reads only the
kinds the run needs: the model's (depth or rgb) and the detector's (the same, or segmentation for
``seg``). ``depth_topic`` / ``rgb_topic`` / ``seg_topic`` name them; without a name the bag's only topic of
that kind is used, and two or more are refused with the list (a RealSense bag has a raw and an aligned
depth topic: picking one silently would be a guess). Frames are the messages of the model's topic, timed by
their header stamps (the log time where a stamp is 0); another topic's image joins a frame when its stamp is
the nearest within half a frame period.

**The simulator's extras** (what ``ldvrl-bench dataset bag`` writes; any bag may carry them):
``/ldvrl/action`` ``std_msgs/msg/UInt8`` at the log time of each decision frame's stamp (the action the
in-process run took: :attr:`Frame.recorded_action`), and ``/ldvrl/episode`` ``std_msgs/msg/String`` JSON
events, ``{"event": "start", "episode", "env_seed", "target_id"}`` before an episode's first frame and
``{"event": "end", "outcome", "success", "length"}`` after its last. Without episode events the whole bag
is one episode.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections import deque
from collections.abc import Iterator
from itertools import groupby
from pathlib import Path
from typing import Any

import numpy as np

from ldvrl_runtime.fileio import atomic_directory, atomic_open, check_new_file, check_new_folder, fsync_dir
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io.base import EpisodeStart, Event
from ldvrl_runtime.io.sensor import (
    ENCODINGS,
    FrameSchedule,
    SensorFrame,
    StreamStats,
    decode_depth,
    decode_rgb,
    depth_holes,
    encoding_kind,
    episode_events,
    fit_to_spec,
    image_from_buffer,
    valid_encodings,
)

ROS_INSTALL = "pip install 'ldvrl-bench[ros]'"
IMAGE_TYPE = "sensor_msgs/msg/Image"
ACTION_TOPIC, ACTION_TYPE = "/ldvrl/action", "std_msgs/msg/UInt8"
EPISODE_TOPIC, EPISODE_TYPE = "/ldvrl/episode", "std_msgs/msg/String"
#: Files that are a bag by themselves (rosbags reads both without metadata.yaml).
BAG_FILE_SUFFIXES = (".mcap", ".db3")
#: The kinds a bag source can read, with the option naming each one's topic.
TOPIC_OPTIONS = {"depth": "--depth-topic", "rgb": "--rgb-topic", "segmentation": "--seg-topic"}


def _rosbags() -> Any:
    """The rosbags modules (lazy: an optional extra), or ValueError naming the install command."""
    try:
        from rosbags import highlevel, rosbag2, typesys
    except ImportError:
        raise ValueError(f"ROS 2 bags need the rosbags package: {ROS_INSTALL}") from None
    return highlevel, rosbag2, typesys


def is_bag(path: Path) -> bool:
    """True for a ``.mcap`` / ``.db3`` file name or a folder holding ``metadata.yaml``."""
    return path.suffix.lower() in BAG_FILE_SUFFIXES or (path.is_dir() and (path / "metadata.yaml").is_file())


def _stamp_ns(msg: Any, log_ns: int) -> int:
    st = msg.header.stamp
    ns = int(st.sec) * 1_000_000_000 + int(st.nanosec)
    return ns if ns else int(log_ns)


class BagSource:
    """A ROS 2 bag as tracker events (module docstring).

    Args:
        path: a bag folder (metadata.yaml) or a ``.mcap`` / ``.db3`` file.
        spec: the policy's frame spec (images are fitted to it).
        topics: a topic per kind ("depth", "rgb", "segmentation") the user named; the others are found.
        episodes: read at most this many episodes (None: all).
        schedule: frame / decision timing.

    Raises:
        ValueError: missing or unreadable bag, no image topics, or rosbags not installed.
    """

    def __init__(self, path: str | os.PathLike[str], spec: FrameSpec, *, topics: dict[str, str] | None = None,
                 episodes: int | None = None, schedule: FrameSchedule | None = None) -> None:
        self.path, self.spec, self.n_episodes = Path(path), spec, episodes
        self.schedule = schedule or FrameSchedule()
        self.stats = StreamStats()
        self.named = {k: v for k, v in (topics or {}).items() if v}
        if not self.path.exists():
            raise ValueError(f"bag not found: {self.path}")
        highlevel, _, typesys = _rosbags()
        self._typestore = typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)
        self.image_topics: dict[str, str] = {}  # topic -> encoding of its first message
        self.other_topics: dict[str, str] = {}  # topic -> message type
        self._episode_events: list[tuple[int, dict[str, Any]]] = []
        self._actions: dict[int, int] = {}
        with self._reader() as r:
            for c in r.connections:
                if c.msgtype == IMAGE_TYPE:
                    first = next(r.messages(connections=[c]), None)
                    if first is not None:
                        self.image_topics[c.topic] = str(r.deserialize(first[2], c.msgtype).encoding)
                else:
                    self.other_topics[c.topic] = c.msgtype
            extras = [c for c in r.connections
                      if (c.topic, c.msgtype) in ((ACTION_TOPIC, ACTION_TYPE), (EPISODE_TOPIC, EPISODE_TYPE))]
            # (an empty connection list means "every message" to rosbags)
            for c, log_ns, raw in r.messages(connections=extras) if extras else ():
                msg = r.deserialize(raw, c.msgtype)
                if c.topic == ACTION_TOPIC:
                    self._actions[int(log_ns)] = int(msg.data)
                else:
                    self._episode_events.append((int(log_ns), self._episode_event(msg.data)))
        if not self.image_topics:
            raise ValueError(f"{self.path} has no {IMAGE_TYPE} topics (topics: {self.topic_list()})")
        self.selected: dict[str, str] = {}

    @contextlib.contextmanager
    def _reader(self) -> Iterator[Any]:
        highlevel, _, _ = _rosbags()
        try:
            r = highlevel.AnyReader([self.path], default_typestore=self._typestore)
            r.open()
        except Exception as exc:  # rosbags raises its own errors, sqlite3's and mcap's: all mean "not a bag"
            hint = ""
            if "Profile is not ros2" in str(exc):  # an MCAP of another profile, such as a Foxglove flight recording
                hint = ("; a flight recording (ldvrl-run --record) is for viewers such as Foxglove, not a replay "
                        "source: replay a bag of `ldvrl-bench dataset bag`")
            raise ValueError(f"{self.path} is not a readable ROS 2 bag ({type(exc).__name__}: {exc}){hint}") from None
        try:
            yield r
        except ValueError:
            raise
        except Exception as exc:  # damaged part-way through (a bad zstd chunk, a torn sqlite page): one line too
            raise ValueError(f"{self.path} is damaged past its header ({type(exc).__name__}: "
                             f"{' '.join(str(exc).split())[:200]}); record or copy the bag again") from None
        finally:
            r.close()

    def _episode_event(self, text: str) -> dict[str, Any]:
        try:
            ev = json.loads(text)
        except json.JSONDecodeError:
            raise ValueError(f"{self.path}: {EPISODE_TOPIC} holds {text[:60]!r}, not a JSON episode event") from None
        if not isinstance(ev, dict) or ev.get("event") not in ("start", "end"):
            raise ValueError(f"{self.path}: {EPISODE_TOPIC} event {ev!r} is not {{'event': 'start' | 'end', ...}}")
        return ev

    @property
    def has_outcomes(self) -> bool:
        """Whether the bag says how its episodes ended (episode end events with ``success``)."""
        return any(ev["event"] == "end" and ev.get("success") is not None for _, ev in self._episode_events)

    def topic_list(self) -> str:
        """Every topic with its type (and an image topic's encoding), for error messages."""
        items = [f"{t} ({IMAGE_TYPE} {e})" for t, e in self.image_topics.items()]
        items += [f"{t} ({m})" for t, m in self.other_topics.items()]
        return ", ".join(items) or "none"

    @property
    def channels(self) -> tuple[str, ...]:
        """The frame kinds this bag has a topic for (topics of unknown encodings count for none)."""
        kinds = set(self.named) | {ENCODINGS[e] for e in self.image_topics.values() if e in ENCODINGS}
        return tuple(k for k in ("depth", "rgb", "segmentation") if k in kinds)

    def select(self, kinds: tuple[str, ...]) -> None:
        """Choose the topic of each kind the run reads (the first is the frames' topic).

        Raises:
            ValueError: a named topic is missing or of another kind; a kind has no topic, or several.
        """
        self.selected = {}
        for kind in dict.fromkeys(kinds):
            option = TOPIC_OPTIONS[kind]
            name = self.named.get(kind)
            if name is not None:
                if name not in self.image_topics:
                    raise ValueError(f"{option} {name} is not an image topic of {self.path}; topics: "
                                     f"{self.topic_list()}")
                got = encoding_kind(self.image_topics[name], f"{option} {name}")
                if got != kind:
                    raise ValueError(f"{option} {name} is a {got} topic ({self.image_topics[name]}), not {kind}")
                self.selected[kind] = name
                continue
            found = [t for t, e in self.image_topics.items() if ENCODINGS.get(e) == kind]
            if len(found) == 1:
                self.selected[kind] = found[0]
                continue
            if found:
                raise ValueError(f"{self.path} has {len(found)} {kind} topics ({', '.join(found)}): choose one with "
                                 f"{option}")
            unknown = [f"{t} {e}" for t, e in self.image_topics.items() if e not in ENCODINGS]
            hint = f"; {', '.join(unknown)}: valid encodings are {valid_encodings()}" if unknown else ""
            raise ValueError(f"{self.path} has no {kind} image topic (topics: {self.topic_list()}){hint}")

    def describe(self) -> dict[str, Any]:
        return {"name": "rosbag", "path": str(self.path), "topics": dict(self.selected),
                "recorded_actions": len(self._actions), "episodes_in_bag": self._n_starts(), **self.stats.as_dict()}

    def _n_starts(self) -> int:
        return sum(ev["event"] == "start" for _, ev in self._episode_events)

    # -- reading ------------------------------------------------------------------------------------------
    def _decode(self, kind: str, msg: Any, where: str) -> tuple[np.ndarray, int]:
        enc = str(msg.encoding)
        got = encoding_kind(enc, where)
        if got != kind:
            raise ValueError(f"{where} switched to encoding {enc!r} ({got}), not {kind}")
        px = image_from_buffer(msg.data, int(msg.height), int(msg.width), int(msg.step), enc, bool(msg.is_bigendian),
                               where)
        px = fit_to_spec(px, self.spec, kind)  # before decoding: both rules are per pixel, and 72 x 128 is fewer
        if kind == "depth":
            return decode_depth(px, enc, self.spec.max_depth_m), depth_holes(px, enc)
        if kind == "rgb":
            return decode_rgb(px, enc), 0
        return px.astype(np.int32), 0

    def _frames(self) -> Iterator[tuple[int, SensorFrame]]:
        """(episode index or -1 outside episodes, frame) in stamp order of the frames' topic."""
        if not self.selected:
            raise ValueError("BagSource.select(kinds) must run before the bag is read")
        kinds = list(self.selected)
        primary_kind, primary = kinds[0], self.selected[kinds[0]]
        secondary = {self.selected[k]: k for k in kinds[1:]}
        tol = round(self.schedule.frame_period_s * 0.5e9)
        starts = sorted(t for t, ev in self._episode_events if ev["event"] == "start")
        t0: int | None = None
        pending: deque[tuple[int, Any]] = deque()
        buffered: dict[str, deque[tuple[int, Any]]] = {t: deque() for t in secondary}
        newest = dict.fromkeys(secondary, -1)

        def assemble(st: int, msg: Any) -> tuple[int, SensorFrame]:
            img, holes = self._decode(primary_kind, msg, primary)
            sf = SensorFrame((st - (t0 or 0)) / 1e9, recorded_action=self._actions.get(st), holes=holes)
            setattr(sf, _FIELD[primary_kind], img)
            for topic, kind in secondary.items():
                q = buffered[topic]
                while q and q[0][0] < st - tol:
                    q.popleft()
                best = min(q, key=lambda item: abs(item[0] - st), default=None)
                if best is not None and abs(best[0] - st) <= tol:
                    setattr(sf, _FIELD[kind], self._decode(kind, best[1], topic)[0])
            ep = (np.searchsorted(starts, st, side="right") - 1) if starts else 0
            return int(ep), sf

        with self._reader() as r:
            conns = [c for c in r.connections if c.topic in self.selected.values() and c.msgtype == IMAGE_TYPE]
            for c, log_ns, raw in r.messages(connections=conns):
                msg = r.deserialize(raw, c.msgtype)
                st = _stamp_ns(msg, log_ns)
                if t0 is None:
                    t0 = st
                if c.topic == primary:
                    pending.append((st, msg))
                else:
                    buffered[c.topic].append((st, msg))
                    newest[c.topic] = max(newest[c.topic], st)
                while pending and all(newest[t] >= pending[0][0] for t in secondary):
                    yield assemble(*pending.popleft())
            while pending:
                yield assemble(*pending.popleft())

    def __iter__(self) -> Iterator[Event]:
        starts = [ev for _, ev in sorted(self._episode_events, key=lambda x: x[0]) if ev["event"] == "start"]
        ends = [ev for _, ev in sorted(self._episode_events, key=lambda x: x[0]) if ev["event"] == "end"]
        done = 0
        for ep, group in groupby(self._frames(), key=lambda item: item[0]):
            if ep < 0:
                self.stats.extra["frames_outside_episodes"] = sum(1 for _ in group)
                continue
            if self.n_episodes is not None and done >= self.n_episodes:
                return
            head = starts[ep] if ep < len(starts) else {}
            tail = ends[ep] if ep < len(ends) else {}
            start = EpisodeStart(done, env_seed=head.get("env_seed"), target_id=head.get("target_id"),
                                 frame_period_s=self.schedule.frame_period_s,
                                 info={"bag_episode": ep, "recorded_outcome": tail.get("outcome")})
            end = {"outcome": tail.get("outcome"), "success": tail.get("success"),
                   "info": {"recorded_length": tail.get("length")} if tail else {}}
            yield from episode_events(start, (sf for _, sf in group), self.spec, self.schedule, self.stats, end)
            done += 1


_FIELD = {"depth": "depth_m", "rgb": "rgb", "segmentation": "seg"}


class BagWriter:
    """Write a ROS 2 bag of tracker frames, actions and episode events (the module docstring's topics).

    ``out`` ending ``.mcap`` or ``.db3`` is one file (the storage's own); any other name is a bag folder
    (metadata.yaml + one storage file, ``storage`` "mcap" or "sqlite3"). The bag is written in a hidden
    temporary sibling and moved into place on a clean exit (never half a bag under the name); an existing
    ``out`` is refused unless ``force``.

    Usage::

        with BagWriter("run.mcap") as bag:
            bag.image("/camera/depth/image", stamp_ns, depth_m, "32FC1")
            bag.action(stamp_ns, 3)
            bag.episode(stamp_ns, {"event": "start", "episode": 0})
    """

    def __init__(self, out: str | os.PathLike[str], *, storage: str = "mcap", force: bool = False,
                 frame_id: str = "camera") -> None:
        _, rosbag2, typesys = _rosbags()
        self.out = Path(out)
        suffix = self.out.suffix.lower()
        self.single_file = suffix in BAG_FILE_SUFFIXES
        if self.single_file:
            storage = "mcap" if suffix == ".mcap" else "sqlite3"
            check_new_file(self.out, force=force)
        else:
            check_new_folder(self.out, force=force)
        plugins = {"mcap": rosbag2.StoragePlugin.MCAP, "sqlite3": rosbag2.StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise ValueError(f"bag storage {storage!r} is not one of {', '.join(plugins)}")
        self.storage, self.frame_id = storage, frame_id
        self._rosbag2, self._ts = rosbag2, typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)
        self._conns: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.out.parent / f".{self.out.name}.writing{os.getpid()}"
        shutil.rmtree(self._tmp, ignore_errors=True)
        self._tmp.mkdir()
        stem = self.out.stem if self.single_file else self.out.name
        plugin = self._rosbag2.StoragePlugin.MCAP if self.storage == "mcap" else self._rosbag2.StoragePlugin.SQLITE3
        self._bag_dir = self._tmp / stem
        self._writer = self._rosbag2.Writer(self._bag_dir, version=9, storage_plugin=plugin)
        if self.storage == "mcap":  # zstd chunks, as `ros2 bag record --storage mcap` can write and every reader reads
            self._writer.set_compression(self._rosbag2.CompressionMode.STORAGE, self._rosbag2.CompressionFormat.ZSTD)
        self._writer.open()
        return self

    def _write(self, topic: str, msgtype: str, stamp_ns: int, msg: Any) -> None:
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self._ts)
        self._writer.write(conn, int(stamp_ns), self._ts.serialize_cdr(msg, msgtype))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def image(self, topic: str, stamp_ns: int, img: np.ndarray, encoding: str) -> None:
        """One ``sensor_msgs/Image``: depth metres as 32FC1 (as is) or 16UC1 (rounded mm, clipped to
        1..65535 so a real reading never becomes the 0 of "no reading"); rgb8 (H, W, 3); mono16 ids."""
        kind = encoding_kind(encoding, f"image for {topic}")
        a = np.asarray(img)
        if encoding == "16UC1":
            px = np.clip(np.rint(a.astype(np.float64) * 1000.0), 1, 65535).astype("<u2")
        elif encoding == "32FC1":
            px = a.astype("<f4")
        elif kind == "rgb":
            px = (a if encoding == "rgb8" else a[..., ::-1]).astype(np.uint8)
        else:
            px = a.astype("<u2")
        px = np.ascontiguousarray(px)
        ts = self._ts.types
        h, w = px.shape[:2]
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        msg = ts[IMAGE_TYPE](header=ts["std_msgs/msg/Header"](stamp=ts["builtin_interfaces/msg/Time"](
            sec=sec, nanosec=nsec), frame_id=self.frame_id), height=h, width=w, encoding=encoding, is_bigendian=0,
            step=px.strides[0], data=px.reshape(-1).view(np.uint8))
        self._write(topic, IMAGE_TYPE, stamp_ns, msg)

    def action(self, stamp_ns: int, action: int) -> None:
        """The action taken at the decision frame stamped ``stamp_ns``."""
        self._write(ACTION_TOPIC, ACTION_TYPE, stamp_ns, self._ts.types[ACTION_TYPE](data=int(action)))

    def episode(self, stamp_ns: int, event: dict[str, Any]) -> None:
        """An episode event (``{"event": "start" | "end", ...}``, JSON)."""
        self._write(EPISODE_TOPIC, EPISODE_TYPE, stamp_ns, self._ts.types[EPISODE_TYPE](data=json.dumps(event)))

    def __exit__(self, exc_type: object, *exc: object) -> None:
        try:
            if exc_type is not None:
                self._writer.abort()
                return
            self._writer.close()
            if self.single_file:
                written = next(p for p in self._bag_dir.iterdir() if p.suffix in BAG_FILE_SUFFIXES)
                with open(written, "rb") as src, atomic_open(self.out, "wb") as dst:
                    shutil.copyfileobj(src, dst)
            elif self.out.is_dir():  # --force into an existing folder: replace the bag's own files, keep the rest
                new = {f.name for f in self._bag_dir.iterdir()}
                for f in self._bag_dir.iterdir():
                    os.replace(f, self.out / f.name)
                for name in new:  # this bag's storage file under the other storage's name: an older bag of ours
                    for other in BAG_FILE_SUFFIXES:
                        stale = self.out / (Path(name).stem + other)
                        if stale.name not in new and stale.is_file():
                            stale.unlink()
                fsync_dir(self.out)
            else:
                with atomic_directory(self.out) as folder:
                    for f in self._bag_dir.iterdir():
                        os.replace(f, folder / f.name)
                    fsync_dir(folder)
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)
