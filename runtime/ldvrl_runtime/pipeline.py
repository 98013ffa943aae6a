"""The tracker: camera frames in, velocity commands out (one decision per ``decide`` frame).

One decision walks: ring buffer of the last ``n_frames`` frames -> detector on the newest frame ->
box -> :func:`ldvrl_runtime.frames.obs_to_arrays` (THE preprocessing) -> policy -> argmax -> action
id -> :meth:`ActionSpeeds.command` -> :class:`VelocityCommand`. Each stage is timed
(``detect``, ``preprocess``, ``infer``, and ``total`` for the whole decision) with
:class:`ldvrl_runtime.timing.StageTimer`; ``ingest`` times each frame's validation and buffering.

Frame-fault policy (:class:`FaultPolicy`; every case is counted in ``Tracker.faults``):

* **NaN / inf depth pixels**: up to ``max_invalid_fraction`` of the frame, they are repaired to
  "far" (``max_depth_m``, what :func:`~ldvrl_runtime.frames.normalize_depth` does with NaN) and the
  frame is used (``nonfinite_repaired``); more than that, the frame is rejected
  (``nonfinite_rejected``).
* **Wrong shape or dtype**, or a frame without the image the policy needs: rejected
  (``bad_shape`` / ``bad_dtype`` / ``missing_channel``).
* A **rejected** frame still occupies its time slot: the slot repeats the newest good frame, so the
  stack keeps its 0.1 s spacing (the box, too, comes from that good frame).
* **Out-of-order or duplicate timestamp**, or a non-finite one: dropped (``out_of_order``).
* **Dropped frames** (a gap of more than ``gap_tolerance`` frame periods): up to ``max_fill_frames``
  missing slots are filled by repeating the newest frame (``dropped_filled`` counts the slots); a
  longer gap makes the stack stale, so the buffer restarts from the new frame (``stale_reset``).
* **No good frame for ``hover_after_periods`` periods** (or none yet) when a decision is due: the
  command is Hover (``no_frame_hover``), never a guess from old frames.
* A decision whose newest good frame has **no image of the detector's kind** (an RGB detector on a
  depth-only stream): no box, "target not visible" (``detector_channel_missing``, counted per decision), so
  that a mis-wired pipeline shows in the report.
* Detector failure on its input (wrong kind of image, ValueError): no box, "target not visible"
  (``detector_error``); the detector itself raising anything else (a broken model): Hover, counted as
  ``detector_error`` too; non-finite Q-values: Hover (``nonfinite_q``); the policy raising: Hover
  (``policy_error``). Never a stale command.
* **Target lost** (``lost_hover_after`` = N, off by default): from the N-th consecutive decision
  without a box, Hover (``target_lost_hover``), the env's ``lost`` rule; decisions resume when the box
  comes back. ``ldvrl-run --sink mavlink`` turns it on with N = 1 (the env's ``lost_after_steps``).

The tracker never raises on a frame: it repeats, rejects or hovers, as above.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ldvrl_runtime.actions import Action, ActionSpeeds, VelocityCommand
from ldvrl_runtime.detectors.base import Detector, detection_to_box
from ldvrl_runtime.frames import NO_BOX, OBS_FRAMES_KEY, FrameBuffer, FrameSpec, obs_to_arrays
from ldvrl_runtime.io.base import ClosedLoopSource, EpisodeEnd, EpisodeStart, Frame
from ldvrl_runtime.policy import Policy
from ldvrl_runtime.timing import StageTimer

#: Fault counters of :attr:`Tracker.faults`, in the order of the module docstring.
FAULTS = ("nonfinite_repaired", "nonfinite_rejected", "bad_shape", "bad_dtype", "missing_channel", "out_of_order",
          "dropped_filled", "stale_reset", "no_frame_hover", "detector_channel_missing", "detector_error",
          "nonfinite_q", "policy_error", "target_lost_hover")
STAGES = ("detect", "preprocess", "infer", "total")


@dataclass(frozen=True)
class FaultPolicy:
    """Thresholds of the frame-fault policy (module docstring).

    Attributes:
        max_invalid_fraction: NaN/inf pixels above this fraction of a depth frame reject it.
        gap_tolerance: a frame more than this many frame periods after the previous one means frames
            were dropped in between.
        max_fill_frames: at most this many dropped frames are filled by repetition; more resets the stack.
        hover_after_periods: no good frame for this many periods when a decision is due -> Hover.
        lost_hover_after: Hover from the N-th consecutive decision without a box (None: off, so that
            the tracker flies exactly as ``evaluate``; the env ends such an episode as "lost" anyway).
    """

    max_invalid_fraction: float = 0.25
    gap_tolerance: float = 1.5
    max_fill_frames: int = 2
    hover_after_periods: float = 5.0
    lost_hover_after: int | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_invalid_fraction < 1.0:
            raise ValueError(f"FaultPolicy.max_invalid_fraction must be in [0, 1), got {self.max_invalid_fraction!r}")
        if not self.gap_tolerance > 1.0:
            raise ValueError(f"FaultPolicy.gap_tolerance must be > 1 period, got {self.gap_tolerance!r}")
        if isinstance(self.max_fill_frames, bool) or not isinstance(self.max_fill_frames, int) or \
                self.max_fill_frames < 0:
            raise ValueError(f"FaultPolicy.max_fill_frames must be an integer >= 0, got {self.max_fill_frames!r}")
        if not self.hover_after_periods > 0:
            raise ValueError(f"FaultPolicy.hover_after_periods must be > 0, got {self.hover_after_periods!r}")
        n = self.lost_hover_after
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            raise ValueError(f"FaultPolicy.lost_hover_after must be an integer >= 1 or None, got {n!r}")


@dataclass(frozen=True)
class Decision:
    """One decision of the tracker.

    Attributes:
        action: the action id (Hover for failsafe decisions).
        command: its velocity command.
        q_values: the policy's Q-values (None when no policy ran).
        box: the pixel box the decision used (``NO_BOX`` when not visible).
        reason: "policy", or why it hovered ("no_frame_hover", "nonfinite_q", "policy_error",
            "detector_error", "target_lost_hover").
        timestamp_s: the time the decision refers to.
    """

    action: int
    command: VelocityCommand
    q_values: np.ndarray | None
    box: np.ndarray
    reason: str
    timestamp_s: float


class Tracker:
    """Frames -> decisions, with the fault policy and per-stage timing of the module docstring.

    Args:
        detector: finds the target's box in the newest frame (its ``input_kind`` picks the image); None
            when it is only known per episode (``reset(detector=...)``, e.g. the seg detector's target id).
        policy: the Q-network (``OnnxPolicy``, or any :class:`~ldvrl_runtime.policy.Policy`).
        spec: the frame layout the policy expects (checked against ``policy.spec`` when it has one).
        speeds: the action speeds the policy was trained with.
        faults: the fault policy's thresholds.
        frame_period_s: nominal time between frames (EpisodeStart gives it per episode via ``reset``).
    """

    def __init__(self, detector: Detector | None, policy: Policy, spec: FrameSpec, speeds: ActionSpeeds, *,
                 faults: FaultPolicy | None = None, frame_period_s: float = 0.1) -> None:
        pspec = getattr(policy, "spec", None)
        if pspec is not None and pspec != spec:
            raise ValueError(f"the policy expects frames {pspec.to_dict()}, the tracker was given {spec.to_dict()}")
        self.detector, self.policy, self.spec, self.speeds = detector, policy, spec, speeds
        self.fault_policy = faults or FaultPolicy()
        self.timer = StageTimer()
        self.faults = dict.fromkeys(FAULTS, 0)
        self.decisions = 0
        self._kind = spec.input_kind
        shape = (spec.height, spec.width) if self._kind == "depth" else (spec.height, spec.width, 3)
        self.buffer = FrameBuffer(spec.n_frames, shape, np.float32 if self._kind == "depth" else np.uint8)
        self.reset(frame_period_s=frame_period_s)

    def reset(self, *, detector: Detector | None = None, frame_period_s: float | None = None) -> None:
        """Start a new episode: empty buffer (counters and timings are kept across episodes)."""
        if detector is not None:
            self.detector = detector
        if frame_period_s is not None:
            if not (math.isfinite(frame_period_s) and frame_period_s > 0):
                raise ValueError(f"frame_period_s must be positive, got {frame_period_s!r}")
            self.frame_period_s = float(frame_period_s)
        self.buffer.clear()
        self._detector_input: np.ndarray | None = None
        self._last_seen_s: float | None = None  # newest timestamp of a frame in its slot (good or rejected)
        self._last_good_s: float | None = None  # newest timestamp of an accepted frame
        self._unseen = 0  # consecutive decisions without a box (the lost rule)

    # -- frames ---------------------------------------------------------------------------------------
    def push(self, frame: Frame) -> bool:
        """Take one frame through the fault policy; True when it entered the buffer as itself."""
        t0 = time.perf_counter_ns()
        try:
            return self._push(frame)
        finally:
            self.timer.add("ingest", (time.perf_counter_ns() - t0) / 1e6)

    def _push(self, frame: Frame) -> bool:
        t = float(frame.timestamp_s)
        if not math.isfinite(t) or (self._last_seen_s is not None and t <= self._last_seen_s):
            self.faults["out_of_order"] += 1
            return False
        self._account_gap(t)
        self._last_seen_s = t
        image = self._checked_image(frame)
        if image is None:  # rejected: its slot repeats the newest good frame
            if len(self.buffer):
                self.buffer.repeat_newest()
            return False
        self.buffer.push(image)
        self._last_good_s = t
        det = None if self.detector is None else frame.channel(self.detector.input_kind.value)
        self._detector_input = None if det is None else np.asarray(det)
        return True

    def _account_gap(self, t: float) -> None:
        if self._last_seen_s is None or not len(self.buffer):
            return
        periods = (t - self._last_seen_s) / self.frame_period_s
        if periods <= self.fault_policy.gap_tolerance:
            return
        missed = max(1, round(periods) - 1)
        if missed <= self.fault_policy.max_fill_frames:
            self.buffer.repeat_newest(missed)
            self.faults["dropped_filled"] += missed
        else:
            self.buffer.clear()
            self._detector_input = None
            self.faults["stale_reset"] += 1

    def _checked_image(self, frame: Frame) -> np.ndarray | None:
        raw = frame.channel(self._kind)
        if raw is None:
            self.faults["missing_channel"] += 1
            return None
        img = np.asarray(raw)
        if img.shape != self.buffer.shape:
            self.faults["bad_shape"] += 1
            return None
        if self._kind == "rgb":
            if img.dtype != np.uint8:
                self.faults["bad_dtype"] += 1
                return None
            return img
        if not np.issubdtype(img.dtype, np.floating):
            self.faults["bad_dtype"] += 1
            return None
        finite = np.isfinite(img)
        if not finite.all():
            invalid = 1.0 - float(np.count_nonzero(finite)) / finite.size
            if invalid > self.fault_policy.max_invalid_fraction:
                self.faults["nonfinite_rejected"] += 1
                return None
            self.faults["nonfinite_repaired"] += 1
            img = np.where(finite, img, np.float32(self.spec.max_depth_m))
        return img

    # -- decisions ------------------------------------------------------------------------------------
    def decide(self, now_s: float | None = None) -> Decision:
        """The command due now (``now_s``: the source's clock; default the newest frame's time)."""
        now = self._last_seen_s if now_s is None else float(now_s)
        limit = self.fault_policy.hover_after_periods * self.frame_period_s
        if self._last_good_s is None or now is None or now - self._last_good_s > limit:
            self.faults["no_frame_hover"] += 1
            return self._hover("no_frame_hover", now)
        t0 = time.perf_counter_ns()
        timer = self.timer
        with timer.stage("detect"):
            box = self._detect()
        if box is None:  # the detector itself failed
            return self._hover("detector_error", now)
        self._unseen = self._unseen + 1 if bool(np.all(box < 0)) else 0  # frames.box_to_input's missing rule
        lost_after = self.fault_policy.lost_hover_after
        if lost_after is not None and self._unseen >= lost_after:
            self.faults["target_lost_hover"] += 1
            return self._hover("target_lost_hover", now, box=box)
        with timer.stage("preprocess"):
            frames, bbox = obs_to_arrays({OBS_FRAMES_KEY[self._kind]: self.buffer.stack(), "bounding_box": box},
                                         self.spec)
        try:
            with timer.stage("infer"):
                q = np.asarray(self.policy.q_values(frames, bbox), dtype=np.float32)
        except Exception:  # a failsafe: whatever broke in the model, the command is Hover, not a guess
            self.faults["policy_error"] += 1
            return self._hover("policy_error", now, box=box)
        if not np.all(np.isfinite(q)):
            self.faults["nonfinite_q"] += 1
            return self._hover("nonfinite_q", now, q, box)
        action = int(np.argmax(q))
        command = self.speeds.command(action)
        timer.add("total", (time.perf_counter_ns() - t0) / 1e6)
        self.decisions += 1
        return Decision(action, command, q, box, "policy", now)

    def step(self, frame: Frame) -> Decision | None:
        """``push(frame)``, then ``decide()`` when the frame says a command is due."""
        self.push(frame)
        return self.decide(frame.timestamp_s) if frame.decide else None

    def _detect(self) -> np.ndarray | None:
        """The box (``NO_BOX`` when not visible or the input was refused); None when the detector broke."""
        if self.detector is None:
            raise ValueError("the tracker has no detector: give one, or reset(detector=...) at the episode start")
        if self._detector_input is None:  # the newest good frame has no image of the detector's kind
            self.faults["detector_channel_missing"] += 1
            return NO_BOX.copy()
        try:
            return detection_to_box(self.detector.detect(self._detector_input))
        except ValueError:
            self.faults["detector_error"] += 1
            return NO_BOX.copy()
        except Exception:  # the detector itself failed (not its input): the decision hovers
            self.faults["detector_error"] += 1
            return None

    def _hover(self, reason: str, now: float | None, q: np.ndarray | None = None,
               box: np.ndarray | None = None) -> Decision:
        a = int(Action.HOVER)
        return Decision(a, self.speeds.command(a), q, NO_BOX.copy() if box is None else box, reason,
                        float("nan") if now is None else now)

    def report(self) -> dict[str, Any]:
        """Decisions, fault counts, the fault policy and per-stage latency (p50/p90/p99...)."""
        return {"decisions": self.decisions, "faults": dict(self.faults), "fault_policy": asdict(self.fault_policy),
                "stages": self.timer.summary()}


def serve(source: Any, tracker: Tracker, sink: Any, *, detector_for: Any = None,
          on_episode: Any = None, recorder: Any = None) -> list[dict[str, Any]]:
    """Run ``source`` through ``tracker`` into ``sink``: the loop of ``ldvrl-run``.

    Every ``decide`` frame's command goes to ``sink`` and, for a closed-loop source, back to the
    source (``actuate``), which steps the world before its next frame. Decisions of a replay are
    compared with the recorded actions.

    Args:
        source: an iterable of events (:mod:`ldvrl_runtime.io.base`).
        tracker: the tracker (reset at every EpisodeStart).
        sink: a :class:`~ldvrl_runtime.io.base.Sink` (not closed here: the caller owns it).
        detector_for: ``EpisodeStart -> Detector | None``: a detector for the episode (the ``seg``
            detector needs the episode's target id); None keeps the tracker's.
        on_episode: called with each finished episode's record (progress bars).
        recorder: a flight recorder (:class:`~ldvrl_runtime.io.flight_mcap.FlightRecorder`): ``event(ev)`` for
            every event before the tracker sees it, ``decision(d, sent)`` after each decision with the
            command the sink sent (clamped into its envelope); None records nothing.

    Returns:
        One record per finished episode: episode, env_seed, outcome, success, length (the source's
        count), decisions, hovers (failsafe decisions), compared and agreed (replays).
    """
    actuate = source.actuate if isinstance(source, ClosedLoopSource) else None
    records: list[dict[str, Any]] = []
    cur: dict[str, Any] | None = None
    for ev in source:
        if recorder is not None:
            recorder.event(ev)
        if isinstance(ev, EpisodeStart):
            det = detector_for(ev) if detector_for is not None else None
            tracker.reset(detector=det, frame_period_s=ev.frame_period_s)
            cur = {"episode": ev.episode, "env_seed": ev.env_seed, "decisions": 0, "hovers": 0, "compared": 0,
                   "agreed": 0}
        elif isinstance(ev, Frame):
            if cur is None:
                raise ValueError("the source yielded a frame before its first EpisodeStart")
            d = tracker.step(ev)
            sink.tick(ev.timestamp_s)
            if d is None:
                continue
            sink.send(d.command, d.timestamp_s, d.action if d.reason == "policy" else None)
            if recorder is not None:
                recorder.decision(d, sink.last)
            if actuate is not None:
                actuate(d.command)
            cur["decisions"] += 1
            cur["hovers"] += d.reason != "policy"
            if ev.recorded_action is not None:
                cur["compared"] += 1
                cur["agreed"] += int(d.action == ev.recorded_action)
        elif isinstance(ev, EpisodeEnd):
            if cur is None:
                raise ValueError("the source ended an episode it never started")
            cur.update(outcome=ev.outcome, success=ev.success, length=ev.length, **ev.info)
            records.append(cur)
            if on_episode is not None:
                on_episode(cur)
            cur = None
    return records
