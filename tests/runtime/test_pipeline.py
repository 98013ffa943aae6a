"""The tracker: ring buffer, the frame-fault policy case by case, per-stage timing, and the serve loop."""

from __future__ import annotations

import numpy as np
import pytest
from policy_models import write_policy

from ldvrl_runtime.actions import Action, ActionSpeeds
from ldvrl_runtime.detectors import SegMaskDetector
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io import EpisodeEnd, EpisodeStart, Frame, NullSink
from ldvrl_runtime.pipeline import FAULTS, FaultPolicy, Tracker, serve
from ldvrl_runtime.policy import OnnxPolicy

SPEC = FrameSpec(width=8, height=6, n_frames=5, max_depth_m=10.0)
H, W = SPEC.height, SPEC.width
TARGET = 7


class SpyPolicy:
    """Returns fixed Q-values and keeps the inputs it was given."""

    n_actions = 8

    def __init__(self, q: list[float] | None = None) -> None:
        self.q = np.array(q if q is not None else [0, 0, 0, 0, 0, 0, 1, 0], np.float32)
        self.seen: list[tuple[np.ndarray, np.ndarray]] = []

    def q_values(self, frames: np.ndarray, bbox: np.ndarray) -> np.ndarray:
        self.seen.append((frames.copy(), bbox.copy()))
        return self.q

    def act(self, frames: np.ndarray, bbox: np.ndarray) -> int:
        return int(np.argmax(self.q_values(frames, bbox)))


def seg_with_target() -> np.ndarray:
    seg = np.zeros((H, W), np.int32)
    seg[1:3, 2:5] = TARGET  # box (2, 1, 5, 3)
    return seg


def frame(t: float, depth: float | np.ndarray, *, decide: bool = False, seg: np.ndarray | None = None) -> Frame:
    d = np.full((H, W), depth, np.float32) if np.isscalar(depth) else depth
    return Frame(timestamp_s=t, depth_m=d, seg=seg_with_target() if seg is None else seg, decide=decide)


def make_tracker(policy: SpyPolicy | None = None, **faults: float) -> tuple[Tracker, SpyPolicy]:
    pol = policy or SpyPolicy()
    tr = Tracker(SegMaskDetector(target_id=TARGET), pol, SPEC, ActionSpeeds(), faults=FaultPolicy(**faults))
    return tr, pol


def stacked_depths(pol: SpyPolicy) -> list[float]:
    """The (uniform) normalised depth of each frame of the last input, oldest first, in metres."""
    frames = pol.seen[-1][0]
    return [round(float(f.mean()) * SPEC.max_depth_m, 4) for f in frames]


# The FrameBuffer ring itself is tested in tests/runtime/test_frames.py (it lives in ldvrl_runtime.frames).


# ---------------------------------------------------------------------------------------------- decisions
def test_a_decision_is_the_policy_argmax_on_the_normalised_stack_and_box():
    tr, pol = make_tracker()
    for k in range(5):
        tr.push(frame(0.1 * (k + 1), float(k + 1)))
    d = tr.decide()
    assert d.action == int(Action.MOVE_FORWARD) and d.reason == "policy"
    assert d.command == ActionSpeeds().command(6)
    assert stacked_depths(pol) == [1.0, 2.0, 3.0, 4.0, 5.0]
    np.testing.assert_allclose(pol.seen[-1][1], [2 / 8, 1 / 6, 5 / 8, 3 / 6], rtol=1e-6)
    np.testing.assert_array_equal(d.box, [2, 1, 5, 3])
    assert set(tr.report()["stages"]) == {"ingest", "detect", "preprocess", "infer", "total"}
    assert tr.report()["stages"]["total"]["n"] == 1 and tr.report()["stages"]["ingest"]["n"] == 5
    assert all(v == 0 for v in tr.faults.values())


def test_an_early_decision_pads_the_stack_with_the_oldest_frame():
    tr, pol = make_tracker()
    tr.push(frame(0.1, 2.0))
    tr.push(frame(0.2, 3.0))
    tr.decide()
    assert stacked_depths(pol) == [2.0, 2.0, 2.0, 2.0, 3.0]


# ------------------------------------------------------------------------------------------- frame faults
def test_a_few_nan_pixels_are_repaired_to_far_and_the_frame_is_used():
    tr, pol = make_tracker()
    d = np.full((H, W), 5.0, np.float32)
    d[0, 0], d[0, 1] = np.nan, np.inf  # 2 of 48 pixels
    assert tr.push(frame(0.1, d)) is True
    tr.decide()
    newest = pol.seen[-1][0][-1]
    assert newest[0, 0] == 1.0 and newest[0, 1] == 1.0 and newest[1, 1] == pytest.approx(0.5)
    assert tr.faults["nonfinite_repaired"] == 1 and tr.faults["nonfinite_rejected"] == 0


def test_mostly_nan_frames_are_rejected_and_their_slot_repeats_the_last_good_frame():
    tr, pol = make_tracker(max_invalid_fraction=0.25)
    tr.push(frame(0.1, 1.0))
    tr.push(frame(0.2, 2.0))
    bad = np.full((H, W), np.nan, np.float32)
    bad[:3] = 9.0  # 24 of 48 finite: 50% invalid > 25%
    assert tr.push(frame(0.3, bad)) is False
    tr.push(frame(0.4, 4.0))
    tr.push(frame(0.5, 5.0))
    tr.decide()
    assert stacked_depths(pol) == [1.0, 2.0, 2.0, 4.0, 5.0]
    assert tr.faults["nonfinite_rejected"] == 1 and tr.faults["dropped_filled"] == 0


@pytest.mark.parametrize("bad, fault", [
    (Frame(0.2, depth_m=np.zeros((H + 1, W), np.float32)), "bad_shape"),
    (Frame(0.2, depth_m=np.zeros((H, W), np.uint16)), "bad_dtype"),
    (Frame(0.2, rgb=np.zeros((H, W, 3), np.uint8)), "missing_channel"),
])
def test_frames_of_the_wrong_shape_dtype_or_kind_are_rejected_and_repeated(bad, fault):
    tr, pol = make_tracker()
    tr.push(frame(0.1, 1.0))
    tr.push(frame(0.15, 1.5))
    assert tr.push(bad) is False
    tr.push(frame(0.3, 3.0))  # 0.1 s after the rejected frame: no gap
    d = tr.decide()
    assert d.reason == "policy"
    assert stacked_depths(pol) == [1.0, 1.0, 1.5, 1.5, 3.0]
    assert tr.faults[fault] == 1
    assert sum(tr.faults.values()) == 1


def test_out_of_order_and_duplicate_frames_are_dropped():
    tr, pol = make_tracker()
    tr.push(frame(0.2, 2.0))
    assert tr.push(frame(0.2, 8.0)) is False
    assert tr.push(frame(0.1, 8.0)) is False
    assert tr.push(frame(float("nan"), 8.0)) is False
    tr.push(frame(0.3, 3.0))
    tr.decide()
    assert stacked_depths(pol) == [2.0, 2.0, 2.0, 2.0, 3.0]
    assert tr.faults["out_of_order"] == 3


def test_a_short_gap_is_filled_by_repeating_the_newest_frame():
    tr, pol = make_tracker(max_fill_frames=2)
    tr.push(frame(0.1, 1.0))
    tr.push(frame(0.2, 2.0))
    tr.push(frame(0.5, 5.0))  # 0.3 and 0.4 never arrived
    tr.decide()
    assert stacked_depths(pol) == [1.0, 2.0, 2.0, 2.0, 5.0]
    assert tr.faults["dropped_filled"] == 2 and tr.faults["stale_reset"] == 0


def test_a_long_gap_restarts_the_stack_from_the_new_frame():
    tr, pol = make_tracker(max_fill_frames=2)
    tr.push(frame(0.1, 1.0))
    tr.push(frame(0.2, 2.0))
    tr.push(frame(0.6, 6.0))  # 3 missing > 2
    tr.decide()
    assert stacked_depths(pol) == [6.0, 6.0, 6.0, 6.0, 6.0]
    assert tr.faults["stale_reset"] == 1 and tr.faults["dropped_filled"] == 0


def test_no_frame_for_n_periods_commands_hover():
    tr, pol = make_tracker(hover_after_periods=5)
    d = tr.decide(now_s=0.0)  # nothing yet
    assert d.action == int(Action.HOVER) and d.reason == "no_frame_hover" and d.command == (0.0, 0.0, 0.0, 0.0)
    tr.push(frame(1.0, 1.0))
    assert tr.decide(now_s=1.5).reason == "policy"  # exactly 5 periods: still fresh
    assert tr.decide(now_s=1.51).reason == "no_frame_hover"
    assert tr.faults["no_frame_hover"] == 2
    assert len(pol.seen) == 1


def test_only_bad_frames_for_n_periods_also_hovers():
    tr, _ = make_tracker(hover_after_periods=2)
    tr.push(frame(0.1, 1.0))
    for k in range(2, 6):
        tr.push(Frame(0.1 * k, depth_m=np.zeros((2, 2), np.float32)))
    d = tr.decide()
    assert d.reason == "no_frame_hover" and tr.faults["bad_shape"] == 4


def test_a_detector_failure_means_no_box_not_a_crash():
    tr, pol = make_tracker()
    tr.push(frame(0.1, 1.0, seg=np.zeros((H, W), np.float32)))  # the id mask must be integer
    d = tr.decide()
    assert d.reason == "policy" and tr.faults["detector_error"] == 1
    np.testing.assert_array_equal(pol.seen[-1][1], [-1, -1, -1, -1])


def test_a_frame_without_the_detectors_image_means_no_box_and_is_counted():
    tr, pol = make_tracker()
    tr.push(Frame(timestamp_s=0.1, depth_m=np.full((H, W), 1.0, np.float32)))  # depth only: the seg detector is blind
    d = tr.decide()
    assert d.reason == "policy" and tr.faults["detector_channel_missing"] == 1 and tr.faults["detector_error"] == 0
    np.testing.assert_array_equal(pol.seen[-1][1], [-1, -1, -1, -1])
    tr.push(frame(0.2, 1.0))  # with the mask again: a box, and the counter stays
    tr.decide()
    assert tr.faults["detector_channel_missing"] == 1 and pol.seen[-1][1][0] >= 0


def test_non_finite_q_values_command_hover():
    tr, _ = make_tracker(SpyPolicy([0, 0, np.nan, 0, 0, 0, 1, 0]))
    tr.push(frame(0.1, 1.0))
    d = tr.decide()
    assert d.action == int(Action.HOVER) and d.reason == "nonfinite_q" and tr.faults["nonfinite_q"] == 1


def test_every_fault_counter_is_reported():
    tr, _ = make_tracker()
    assert list(tr.report()["faults"]) == list(FAULTS)


def test_the_fault_policy_validates_its_thresholds():
    with pytest.raises(ValueError, match="max_invalid_fraction"):
        FaultPolicy(max_invalid_fraction=1.0)
    with pytest.raises(ValueError, match="gap_tolerance"):
        FaultPolicy(gap_tolerance=1.0)
    with pytest.raises(ValueError, match="max_fill_frames"):
        FaultPolicy(max_fill_frames=-1)


def test_the_tracker_refuses_a_policy_of_another_frame_spec(tmp_path):
    policy = OnnxPolicy(write_policy(tmp_path / "p.onnx"))  # 128 x 72
    with pytest.raises(ValueError, match="the policy expects frames"):
        Tracker(SegMaskDetector(target_id=1), policy, SPEC, ActionSpeeds())


# ------------------------------------------------------------------------------------------------- serve
class ClosedLoop:
    """A two-episode closed-loop source that records the commands it is given."""

    def __init__(self) -> None:
        self.commands: list[tuple[float, ...]] = []

    def describe(self) -> dict[str, str]:
        return {"name": "fake"}

    def actuate(self, command) -> None:
        self.commands.append(tuple(command))

    def __iter__(self):
        for e in range(2):
            yield EpisodeStart(e, env_seed=10 + e, target_id=TARGET, frame_period_s=0.1)
            for step in range(3):
                for j in range(5):
                    t = 0.5 * step + 0.1 * (j + 1)
                    yield Frame(timestamp_s=round(t, 9), depth_m=np.full((H, W), 1.0, np.float32),
                                seg=seg_with_target(), decide=j == 4, recorded_action=6 if step < 2 else 0)
                assert len(self.commands) == 3 * e + step + 1  # actuated before the next frame is drawn
            yield EpisodeEnd(e, outcome="success" if e == 0 else "lost", success=e == 0, length=3)


def test_serve_sends_each_decision_to_the_sink_and_back_to_a_closed_loop_source():
    tr, _ = make_tracker()
    src, sink = ClosedLoop(), NullSink()
    seen = []
    records = serve(src, tr, sink, detector_for=lambda ev: SegMaskDetector(target_id=ev.target_id),
                    on_episode=seen.append)
    assert [r["outcome"] for r in records] == ["success", "lost"] and seen == records
    assert [r["decisions"] for r in records] == [3, 3]
    assert [(r["compared"], r["agreed"]) for r in records] == [(3, 2), (3, 2)]  # the policy always says 6
    assert src.commands == [tuple(ActionSpeeds().command(6))] * 6
    assert sink.counts["command"] == 6


def test_serve_refuses_frames_outside_an_episode():
    tr, _ = make_tracker()
    with pytest.raises(ValueError, match="before its first EpisodeStart"):
        serve([frame(0.1, 1.0)], tr, NullSink())


def test_an_rgb_policy_gets_normalised_rgb_frames_and_refuses_float_rgb():
    spec = FrameSpec(width=W, height=H, n_frames=2, input_kind="rgb")
    pol = SpyPolicy()
    tr = Tracker(SegMaskDetector(target_id=TARGET), pol, spec, ActionSpeeds())
    red = np.zeros((H, W, 3), np.uint8)
    red[..., 0] = 255
    tr.push(Frame(0.1, rgb=red, seg=seg_with_target()))
    assert tr.push(Frame(0.2, rgb=red.astype(np.float32), seg=seg_with_target())) is False
    tr.decide()
    frames = pol.seen[-1][0]
    assert frames.shape == (6, H, W)  # 2 frames x 3 channels, frame-major
    assert [float(c.mean()) for c in frames] == [1.0, 0.0, 0.0, 1.0, 0.0, 0.0]
    assert tr.faults["bad_dtype"] == 1
