"""The tracker's flight failsafes: target lost for N decisions, the policy or the detector raising -> Hover."""

from __future__ import annotations

import numpy as np
import pytest

from ldvrl_runtime.actions import Action, ActionSpeeds
from ldvrl_runtime.detectors import SegMaskDetector
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io import Frame
from ldvrl_runtime.pipeline import FAULTS, FaultPolicy, Tracker

SPEC = FrameSpec(width=8, height=6, n_frames=5, max_depth_m=10.0)
TARGET = 7
HOVER = int(Action.HOVER)


class ScriptedPolicy:
    """MoveForward's Q-values, except that the calls listed in ``raise_on`` (0-based) raise."""

    n_actions = 8

    def __init__(self, raise_on: tuple[int, ...] = ()) -> None:
        self.calls = 0
        self.raise_on = raise_on

    def q_values(self, frames: np.ndarray, bbox: np.ndarray) -> np.ndarray:
        k, self.calls = self.calls, self.calls + 1
        if k in self.raise_on:
            raise RuntimeError("onnxruntime: [ONNXRuntimeError] : 6 : RUNTIME_EXCEPTION")
        return np.array([0, 0, 0, 0, 0, 0, 1, 0], np.float32)

    def act(self, frames: np.ndarray, bbox: np.ndarray) -> int:
        return int(np.argmax(self.q_values(frames, bbox)))


class BrokenDetector(SegMaskDetector):
    """A detector whose model fails (not its input): anything but ValueError."""

    def detect(self, image):
        raise RuntimeError("the detector's session died")


def seg(visible: bool) -> np.ndarray:
    s = np.zeros((SPEC.height, SPEC.width), np.int32)
    if visible:
        s[1:3, 2:5] = TARGET
    return s


def decide(tr: Tracker, t: float, visible: bool):
    return tr.step(Frame(t, depth_m=np.full((SPEC.height, SPEC.width), 2.0, np.float32), seg=seg(visible),
                         decide=True))


def tracker(policy=None, detector=None, **faults) -> Tracker:
    return Tracker(detector or SegMaskDetector(target_id=TARGET), policy or ScriptedPolicy(), SPEC, ActionSpeeds(),
                   faults=FaultPolicy(**faults))


def test_the_new_counters_are_reported():
    assert {"policy_error", "target_lost_hover"} <= set(FAULTS)
    assert FaultPolicy().lost_hover_after is None  # off: sim and evaluate fly exactly as before


def test_without_the_rule_a_missing_box_still_asks_the_policy():
    tr = tracker()
    d = decide(tr, 0.1, visible=False)
    assert d.reason == "policy" and d.action == int(Action.MOVE_FORWARD) and tr.faults["target_lost_hover"] == 0


def test_lost_after_one_hovers_at_the_first_decision_without_the_target_and_resumes():
    pol = ScriptedPolicy()
    tr = tracker(pol, lost_hover_after=1)
    assert decide(tr, 0.1, visible=True).reason == "policy"
    d = decide(tr, 0.2, visible=False)
    assert (d.action, d.reason, d.command) == (HOVER, "target_lost_hover", (0.0, 0.0, 0.0, 0.0))
    assert pol.calls == 1  # the policy was not asked
    assert decide(tr, 0.3, visible=True).reason == "policy"
    assert tr.faults["target_lost_hover"] == 1


def test_lost_after_three_counts_consecutive_decisions_only():
    tr = tracker(lost_hover_after=3)
    reasons = [decide(tr, 0.1 * (k + 1), visible=v).reason
               for k, v in enumerate([False, False, False, False, True, False, False, False])]
    # unseen streak 1, 2 -> policy; 3, 4 -> hover; seen resets; 1, 2 -> policy, 3 -> hover
    assert reasons == ["policy", "policy", "target_lost_hover", "target_lost_hover", "policy", "policy", "policy",
                       "target_lost_hover"]
    assert tr.faults["target_lost_hover"] == 3


def test_a_new_episode_starts_a_new_streak():
    tr = tracker(lost_hover_after=2)
    decide(tr, 0.1, visible=False)
    tr.reset()
    assert decide(tr, 0.2, visible=False).reason == "policy"  # streak 1 again, not 2


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "1"])
def test_lost_hover_after_must_be_a_positive_integer(bad):
    with pytest.raises(ValueError, match=rf"lost_hover_after must be an integer >= 1 or None, got {bad!r}"):
        FaultPolicy(lost_hover_after=bad)


def test_the_policy_raising_hovers_and_counts_then_decisions_resume():
    tr = tracker(ScriptedPolicy(raise_on=(1,)))
    assert decide(tr, 0.1, visible=True).action == int(Action.MOVE_FORWARD)
    d = decide(tr, 0.2, visible=True)
    assert (d.action, d.reason, d.q_values, d.timestamp_s) == (HOVER, "policy_error", None, 0.2)
    assert tr.faults["policy_error"] == 1 and tr.decisions == 1  # hovers are not policy decisions
    assert decide(tr, 0.3, visible=True).action == int(Action.MOVE_FORWARD)


def test_the_detector_raising_hovers_and_counts_without_asking_the_policy():
    pol = ScriptedPolicy()
    tr = tracker(pol, detector=BrokenDetector(target_id=TARGET))
    d = decide(tr, 0.1, visible=True)
    assert (d.action, d.reason) == (HOVER, "detector_error")
    assert tr.faults["detector_error"] == 1 and pol.calls == 0
