"""DetectorBox: the policy sees a runtime detector's box; the env still judges the episode on the true target."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ldvrl_bench.sim import EnvConfig, TrackingEnv
from ldvrl_bench.sim.wrappers import (
    DISTANCE_BINS_M,
    WRAPPERS,
    DetectorBox,
    DetectorStats,
    box_iou,
    pool_detector_stats,
    wrap,
)
from ldvrl_runtime.detectors import Detection, Detector, DetectorEntry, InputKind, detector_names, register
from ldvrl_runtime.frames import NO_BOX

# Short episodes keep the tests quick (12 steps at most); whatever they end in, the wrapped env is compared
# with the plain one on the same actions.
CFG = EnvConfig(max_steps=12, success_steps=12)
ACTIONS = [6, 6, 2, 3, 6, 7, 0, 1, 6, 6, 2, 7]
SEED = 11


class _Scripted(Detector):
    """A test detector: records every frame it is given and answers ``SCRIPT["answer"]``."""

    name = "test-scripted"

    def __init__(self, kind: str) -> None:
        self.input_kind = InputKind(kind)

    def detect(self, frame: np.ndarray) -> Detection | None:
        SCRIPT["seen"].append(np.array(frame, copy=True))
        return SCRIPT["answer"]


SCRIPT: dict = {"seen": [], "answer": None}
SCRIPTED = "test-y3-scripted"
if SCRIPTED not in detector_names():
    register(DetectorEntry(SCRIPTED, ("depth", "rgb"), ("numpy",), lambda o: _Scripted(o.input_kind),
                           "test: records frames, answers a scripted detection"))


@pytest.fixture
def script():
    SCRIPT["seen"], SCRIPT["answer"] = [], None
    yield SCRIPT
    SCRIPT["seen"], SCRIPT["answer"] = [], None


def _play(env, actions=ACTIONS, seed=SEED):
    """Every (obs, reward, terminated, truncated, info) from reset to the episode's end (reset: reward None)."""
    obs, info = env.reset(seed=seed)
    out = [(obs, None, False, False, info)]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, trunc, info))
        if term or trunc:
            break
    env.close()
    return out


# ------------------------------------------------------------------------------------------ seg: identical
@pytest.mark.parametrize("obs_mode", ["depth", "rgb"])
def test_the_seg_detector_through_the_wrapper_gives_byte_identical_observations(obs_mode):
    reference = _play(TrackingEnv(CFG, obs_mode=obs_mode))
    wrapped_env = DetectorBox(TrackingEnv(CFG, obs_mode=obs_mode), "seg")
    assert wrapped_env.unwrapped.obs_mode == "full"  # the seg detector needs the mask: the env renders it
    assert set(wrapped_env.observation_space.spaces) == set(reference[0][0])  # the policy's keys only
    wrapped = _play(wrapped_env)
    assert len(wrapped) == len(reference)
    for (o1, r1, t1, tr1, i1), (o2, r2, t2, tr2, i2) in zip(reference, wrapped, strict=True):
        assert list(o1) == list(o2)  # same keys in the same order
        for k in o1:
            assert o1[k].dtype == o2[k].dtype and o1[k].shape == o2[k].shape
            assert o1[k].tobytes() == o2[k].tobytes(), k
        assert (r1, t1, tr1, i1["outcome"]) == (r2, t2, tr2, i2["outcome"])
        np.testing.assert_array_equal(i2["true_bounding_box"], o1["bounding_box"])


# ------------------------------------------------------------------------------- frames the detector reads
def test_an_rgb_detector_under_a_depth_policy_reads_the_rgb_frames_the_env_renders(script):
    reference = _play(TrackingEnv(CFG, obs_mode="depth+rgb"))
    env = DetectorBox(TrackingEnv(CFG, obs_mode="depth"), SCRIPTED, input_kind="rgb")
    assert env.unwrapped.obs_mode == "depth+rgb"  # the smallest mode holding depth and RGB
    wrapped = _play(env)
    assert len(script["seen"]) == len(reference)  # one detection per observation, the last one included
    for seen, (ref_obs, *_rest) in zip(script["seen"], reference, strict=True):
        assert seen.dtype == np.uint8 and seen.shape == (CFG.frame_height, CFG.frame_width, 3)
        np.testing.assert_array_equal(seen, ref_obs["rgb_frames"][-1])  # the NEWEST frame
    for (obs, *_), (ref_obs, *_) in zip(wrapped, reference, strict=True):
        assert list(obs) == ["depth_frames", "bounding_box"]  # no rgb_frames leak to the policy
        np.testing.assert_array_equal(obs["depth_frames"], ref_obs["depth_frames"])


def test_a_depth_detector_reads_the_newest_depth_frame_and_the_env_is_not_widened(script):
    reference = _play(TrackingEnv(CFG, obs_mode="depth"))
    env = DetectorBox(TrackingEnv(CFG, obs_mode="depth"), SCRIPTED)  # input kind: the policy's, depth
    assert env.unwrapped.obs_mode == "depth"
    _play(env)
    for seen, (ref_obs, *_rest) in zip(script["seen"], reference, strict=True):
        assert seen.dtype == np.float32
        np.testing.assert_array_equal(seen, ref_obs["depth_frames"][-1])


# --------------------------------------------------------------------------- the env judges on the truth
def test_a_blind_detector_changes_the_box_the_policy_sees_but_not_the_episode(script):
    reference = _play(TrackingEnv(CFG, obs_mode="depth"))
    episodes: list[DetectorStats] = []
    env = DetectorBox(TrackingEnv(CFG, obs_mode="depth"), SCRIPTED, on_episode=episodes.append)
    wrapped = _play(env)  # the same actions: the outcome may only depend on them, never on the detector
    assert [(r, t, tr, i["outcome"]) for _, r, t, tr, i in wrapped] == \
        [(r, t, tr, i["outcome"]) for _, r, t, tr, i in reference]
    for obs, *_ in wrapped:
        np.testing.assert_array_equal(obs["bounding_box"], NO_BOX)
    decisions = reference[:-1]  # the observation an episode ends with is no decision
    visible = sum(bool(o["bounding_box"][2] > o["bounding_box"][0]) for o, *_ in decisions)
    assert visible > 0  # the test means something: the target was in view
    (stats,) = episodes
    assert stats.env_seed == SEED and len(stats.true_box) == len(decisions) == len(reference) - 1
    assert stats.true_box == [bool(o["bounding_box"][2] > o["bounding_box"][0]) for o, *_ in decisions]
    assert stats.detected == [False] * len(decisions)
    assert stats.distance_m == [i["target_distance_m"] for *_, i in decisions]
    summary = wrapped[-1][4]["detector_stats"]
    assert (summary["missed"], summary["false_boxes"], summary["miss_rate"]) == (visible, 0, 1.0)
    assert summary["iou_mean"] is None and summary["env_seed"] == SEED


def test_a_box_everywhere_is_counted_as_false_where_the_target_is_not_visible(script):
    script["answer"] = Detection(10.0, 10.0, 20.0, 20.0)
    cfg = CFG.replace(lost_after_steps=3)  # out of view for 2 decisions before "lost" ends the episode
    reference = _play(TrackingEnv(cfg, obs_mode="depth"), actions=[3] * 12)  # turning left: the target leaves
    episodes: list[DetectorStats] = []
    wrapped = _play(DetectorBox(TrackingEnv(cfg, obs_mode="depth"), SCRIPTED, on_episode=episodes.append),
                    actions=[3] * 12)
    for obs, *_ in wrapped:
        np.testing.assert_array_equal(obs["bounding_box"], np.array([10, 10, 20, 20], np.float32))
    decisions = reference[:-1]
    hidden = [not bool(o["bounding_box"][2] > o["bounding_box"][0]) for o, *_ in decisions]
    assert any(hidden) and not all(hidden)  # the target was seen, then lost from view
    (stats,) = episodes
    assert stats.detected == [True] * len(decisions)
    assert [math.isnan(v) for v in stats.iou] == hidden
    assert pool_detector_stats(episodes)["false_boxes"] == sum(hidden)


def test_stats_cover_each_finished_episode_once_and_a_new_reset_starts_afresh(script):
    episodes: list[DetectorStats] = []
    env = DetectorBox(TrackingEnv(CFG, obs_mode="depth"), SCRIPTED, on_episode=episodes.append)
    env.reset(seed=1)
    env.step(7)  # abandoned after one step: no record
    first = _play(env, seed=2)
    second = _play(env, seed=3)
    assert [s.env_seed for s in episodes] == [2, 3]
    assert [len(s.true_box) for s in episodes] == [len(first) - 1, len(second) - 1]


# ------------------------------------------------------------------------------------ options, refusals
def test_registered_as_detector_box_so_suites_and_evaluate_can_name_it():
    assert WRAPPERS["detector_box"] is DetectorBox
    env = wrap(TrackingEnv(CFG), (("detector_box", {"detector": "seg"}),))
    assert isinstance(env, DetectorBox) and env.summary == "seg (segmentation)"
    env.close()


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"detector": "sonar"}, "unknown detector 'sonar'; choose from seg, yolov4-tiny"),
    ({"detector": "yolov4-tiny", "input_kind": "thermal"}, "reads depth or rgb frames, got input 'thermal'"),
    ({"detector": "yolov4-tiny", "backend": "tensorrt"}, "runs on backend ort or opencv, got 'tensorrt'"),
    ({"detector": "seg", "colour": "red"}, "DetectorBox options: unknown field(s) ['colour']; valid fields: "),
    ({"detector": "seg", "threads": "two"}, "DetectorBox options.threads must be an integer, got 'two'"),
    ({"detector": "seg", "target_id": 3}, "takes the seg detector's target id from the env at each reset"),
])
def test_bad_options_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError) as err:
        DetectorBox(TrackingEnv(CFG), **kwargs)
    assert message in str(err.value)


def test_a_missing_yolo_model_names_the_command_that_makes_it(tmp_path, monkeypatch):
    monkeypatch.setenv("LDVRL_CACHE_DIR", str(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"`ldvrl-bench weights ensure --arch yolov4-tiny --classes 1 "
                                                r"--input rgb --seed 5`"):
        DetectorBox(TrackingEnv(CFG), "yolov4-tiny", input_kind="rgb", seed=5)


# ------------------------------------------------------------------------------------- the statistics
def test_box_iou_by_hand():
    a = np.array([0, 0, 10, 10], np.float32)
    assert box_iou(a, a) == 1.0
    assert box_iou(a, np.array([5, 0, 15, 10], np.float32)) == pytest.approx(50 / 150)  # overlap 5x10
    assert box_iou(a, np.array([10, 0, 20, 10], np.float32)) == 0.0  # edges touch: no area shared
    assert box_iou(a, np.array([2, 2, 4, 4], np.float32)) == pytest.approx(4 / 100)  # inside: 2x2 of 10x10
    assert box_iou(a, NO_BOX) == 0.0 and box_iou(NO_BOX, NO_BOX) == 0.0


def _hand_stats() -> DetectorStats:
    s = DetectorStats(env_seed=7)
    box = np.array([0, 0, 10, 10], np.float32)
    s.add(box, np.array([5, 0, 15, 10], np.float32), 3.9, 1.0)  # both: IoU 1/3
    s.add(box, NO_BOX, 4.0, 2.0)  # missed, on the 4 m edge: the [4, 6) bin
    s.add(NO_BOX, np.array([0, 0, 4, 4], np.float32), 7.0, 3.0)  # a false box
    s.add(NO_BOX, NO_BOX, 12.0, 4.0)  # nothing either way
    s.add(box, box, 20.0, 5.0)  # both: IoU 1
    return s


def test_pooled_statistics_by_hand():
    p = pool_detector_stats([_hand_stats()])
    assert (p["decisions"], p["true_boxes"], p["detections"], p["missed"], p["false_boxes"]) == (5, 3, 3, 1, 1)
    assert p["miss_rate"] == pytest.approx(1 / 3)  # 1 missed of 3 true boxes
    assert p["false_box_rate"] == 0.5  # 1 false box of 2 decisions without a true box
    assert p["iou_mean"] == pytest.approx(2 / 3)  # (1/3 + 1) / 2
    assert p["iou_p10"] == pytest.approx(0.4)  # linear: 1/3 + 0.1 * (1 - 1/3)
    # detect ms 1..5: p50 = 3; p90 at index 3.6 = 4.6; p99 at index 3.96 = 4.96
    assert (p["detect_ms_p50"], p["detect_ms_mean"]) == (3.0, 3.0)
    assert p["detect_ms_p90"] == pytest.approx(4.6) and p["detect_ms_p99"] == pytest.approx(4.96)
    bins = p["by_distance"]
    assert [b["distance_m"] for b in bins] == [[0.0, 4.0], [4.0, 6.0], [6.0, 8.0], [8.0, 10.0], [10.0, 12.0],
                                               [12.0, None]]
    assert len(bins) == len(DISTANCE_BINS_M) - 1
    assert [b["decisions"] for b in bins] == [1, 1, 1, 0, 0, 2]
    assert (bins[0]["iou_mean"], bins[1]["miss_rate"], bins[2]["false_box_rate"]) == (pytest.approx(1 / 3), 1.0, 1.0)
    assert (bins[3]["miss_rate"], bins[3]["false_box_rate"], bins[3]["iou_mean"]) == (None, None, None)
    assert (bins[5]["true_boxes"], bins[5]["false_box_rate"], bins[5]["iou_mean"]) == (1, 0.0, 1.0)


def test_pooling_two_episodes_counts_every_decision_and_the_summary_names_the_seed():
    one, two = _hand_stats(), DetectorStats(env_seed=8)
    two.add(np.array([0, 0, 10, 10], np.float32), NO_BOX, 5.0, 1.0)
    p = pool_detector_stats([one, two])
    assert (p["decisions"], p["true_boxes"], p["missed"]) == (6, 4, 2)
    assert p["miss_rate"] == 0.5  # 2 of 4
    s = two.summary()
    assert s["env_seed"] == 8 and s["missed"] == 1 and "by_distance" not in s
    empty = pool_detector_stats([])
    assert empty["decisions"] == 0 and empty["miss_rate"] is None and empty["detect_ms_p50"] is None
