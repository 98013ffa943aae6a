"""``ldvrl-bench dataset bag``: a ROS 2 bag (MCAP) of the simulator, flown by ``ldvrl-run``'s own loop.

The in-process run is exactly ``ldvrl-run --model M --source sim``: the simulator source, the runtime's
:class:`~ldvrl_runtime.pipeline.Tracker` and :func:`~ldvrl_runtime.pipeline.serve`, the detector built as
``ldvrl-run`` builds it. On the way through, every camera frame and every decision is written to the bag
(:class:`~ldvrl_runtime.io.rosbag.BagWriter`, the runtime's bag format):

* ``/camera/depth/image``: planar depth, ``32FC1`` metres (the floats the run saw: a replay is exact) or
  ``16UC1`` millimetres (what a depth camera streams; the replay then sees depth rounded to 1 mm);
* ``/camera/color/image``: ``rgb8`` (unless ``rgb=False``);
* ``/ldvrl/segmentation``: ``mono16``, the target's mask (1 on the target, 0 elsewhere; the episode start
  event says ``target_id: 1``). A mask, not PyBullet's ids, because those include -1 (no object), which
  mono16 cannot hold; the ``seg`` detector finds the same pixels, hence the same box;
* ``/ldvrl/action`` (``std_msgs/UInt8``): the action of each decision, at its frame's stamp;
* ``/ldvrl/episode``: start / end events (env seed, outcome), so the bag keeps its episodes apart.

Stamps run on a fixed clock (episode 0 starts 1 s after the epoch, each next one on the second after
the previous episode's end plus 1 s), so a bag's contents depend on its inputs only. ``ldvrl-run --source
OUT`` replays it and reports the agreement with the recorded actions (1.0 for 32FC1).
Why a command of its own rather than ``dataset episodes --format bag``: ``episodes`` records 5-frame
observations of a torch ``.pt`` policy through the toolkit's episode runner; a bag is a camera stream
(each frame once, with its time) flown by the runtime with an exported ``.onnx`` model.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ldvrl_bench.sim.source import make_sim_source
from ldvrl_runtime.actions import N_ACTIONS, ActionSpeeds, VelocityCommand
from ldvrl_runtime.detectors.registry import detector_maker
from ldvrl_runtime.io.base import EpisodeEnd, EpisodeStart, Event, Frame, Sink
from ldvrl_runtime.io.rosbag import BagWriter
from ldvrl_runtime.paths import shipped_or_given
from ldvrl_runtime.pipeline import Tracker, serve
from ldvrl_runtime.policy import OnnxPolicy

DEPTH_TOPIC = "/camera/depth/image"
RGB_TOPIC = "/camera/color/image"
SEG_TOPIC = "/ldvrl/segmentation"
DEPTH_ENCODINGS = ("32FC1", "16UC1")
#: Where the bag's clock starts (1 s after the epoch: a stamp of 0 would read as "no stamp").
BAG_START_NS = 1_000_000_000
#: Target id of the segmentation mask in the bag.
BAG_TARGET_ID = 1


class _RecordingTee:
    """The simulator source, writing each event to the bag as it passes (and forwarding the commands)."""

    def __init__(self, inner: Any, bag: BagWriter, depth_encoding: str, rgb: bool) -> None:
        self.inner, self.bag, self.depth_encoding, self.rgb = inner, bag, depth_encoding, rgb
        self.env_seeds = inner.env_seeds
        self._base_ns = BAG_START_NS
        self._last_ns = BAG_START_NS
        self._target_id: int | None = None

    def stamp_ns(self, timestamp_s: float) -> int:
        return self._base_ns + round(timestamp_s * 1e9)

    def describe(self) -> dict[str, Any]:
        return self.inner.describe()  # type: ignore[no-any-return]

    def actuate(self, command: VelocityCommand) -> None:
        self.inner.actuate(command)

    def __iter__(self) -> Iterator[Event]:
        for ev in self.inner:
            if isinstance(ev, EpisodeStart):
                self._target_id = ev.target_id
                self.bag.episode(self._base_ns, {"event": "start", "episode": ev.episode, "env_seed": ev.env_seed,
                                                 "target_id": BAG_TARGET_ID, "frame_period_s": ev.frame_period_s})
            elif isinstance(ev, Frame):
                self._write_frame(ev)
            elif isinstance(ev, EpisodeEnd):
                self.bag.episode(self._last_ns + 1_000_000, {"event": "end", "episode": ev.episode,
                                                             "outcome": ev.outcome, "success": ev.success,
                                                             "length": ev.length})
                self._base_ns = math.ceil((self._last_ns + 1_000_000_000) / 1e9) * 1_000_000_000
            yield ev

    def _write_frame(self, f: Frame) -> None:
        ns = self.stamp_ns(f.timestamp_s)
        self._last_ns = ns
        if f.depth_m is not None:
            self.bag.image(DEPTH_TOPIC, ns, f.depth_m, self.depth_encoding)
        if self.rgb and f.rgb is not None:
            self.bag.image(RGB_TOPIC, ns, f.rgb, "rgb8")
        if f.seg is not None and self._target_id is not None:
            mask = (np.asarray(f.seg) == self._target_id).astype(np.uint16) * BAG_TARGET_ID
            self.bag.image(SEG_TOPIC, ns, mask, "mono16")


class _ActionSink(Sink):
    """Writes the action id of every new command at its decision frame's stamp."""

    name = "bag-actions"

    def __init__(self, tee: _RecordingTee, speeds: ActionSpeeds) -> None:
        super().__init__()
        self.tee = tee
        self._ids = {speeds.command(a): a for a in range(N_ACTIONS)}
        self.actions: list[int] = []

    def _write(self, command: VelocityCommand, timestamp_s: float, kind: str, action: int | None) -> None:
        if kind != "command":
            return
        a = int(action) if action is not None else self._ids[command]
        self.actions.append(a)
        self.tee.bag.action(self.tee.stamp_ns(timestamp_s), a)


def record_bag(model: str | os.PathLike[str], out: str | os.PathLike[str], *, episodes: int = 2, seed: int = 0,
               detector: str = "seg", depth_encoding: str = "32FC1", rgb: bool = True, storage: str = "mcap",
               force: bool = False) -> dict[str, Any]:
    """Fly ``model`` in the simulator as ``ldvrl-run`` does and write the bag ``out`` (module docstring).

    Args:
        model: an exported ``.onnx`` policy (``weights/dqn.onnx``; the shipped one when not found here).
        out: ``.mcap`` / ``.db3`` file, or a bag folder (``storage`` then picks mcap or sqlite3).
        episodes: evaluation episodes; episode i uses env seed ``eval_env_seed(seed, i)`` (as ``evaluate``).
        detector: the in-process run's detector (``seg``: the bag then replays with ``--detector seg``).
        depth_encoding: ``32FC1`` (exact floats) or ``16UC1`` (millimetres).
        rgb: also write the colour frames.
        force: replace an existing ``out``.

    Returns:
        path, bytes, decisions, the in-process run's episodes (env seed, outcome, success, length) and actions.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if depth_encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"depth encoding {depth_encoding!r} is not one of {', '.join(DEPTH_ENCODINGS)}")
    path = shipped_or_given(Path(model), "weights")
    if path.suffix != ".onnx" or not path.is_file():
        raise ValueError(f"--model must be an exported .onnx policy (weights/dqn.onnx), got {str(model)!r}")
    policy = OnnxPolicy(path)
    make_detector, fixed = detector_maker(detector, policy.spec, 1)
    with BagWriter(out, storage=storage, force=force) as bag:
        sim = make_sim_source(spec=policy.spec, speeds=policy.speeds, episodes=episodes, seeds=(seed,))
        tee = _RecordingTee(sim, bag, depth_encoding, rgb)
        sink = _ActionSink(tee, policy.speeds)
        tracker = Tracker(fixed, policy, policy.spec, policy.speeds)
        records = serve(tee, tracker, sink, detector_for=make_detector)
        counts = dict(bag.counts)
    dest = Path(out)
    size = sum(f.stat().st_size for f in dest.iterdir()) if dest.is_dir() else dest.stat().st_size
    return {"path": str(dest), "bytes": size, "decisions": len(sink.actions), "topics": counts,
            "episodes": [{k: r.get(k) for k in ("env_seed", "outcome", "success", "length")} for r in records],
            "actions": sink.actions, "model": str(path), "depth_encoding": depth_encoding}
