"""`ldvrl_bench.training.distill` and `ldvrl-bench agent distill`: DAgger distillation of a Q-ensemble into one
network, on the toy task with a tiny cautious mirrored ensemble as the teacher (the shipped model's rule)."""

from __future__ import annotations

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch
from cli_output import one_line_error
from toy_teacher import SPEC, toy_teacher
from typer.testing import CliRunner

from ldvrl_bench.agents.networks import NetworkConfig, QNetwork, mirror_boxes
from ldvrl_bench.cli import app
from ldvrl_bench.runs.model_files import load_model
from ldvrl_bench.sim.envs import make_env
from ldvrl_bench.training.distill import (
    DistillConfig,
    _collect,
    _episode_settings,
    climb_label,
    distill,
    distill_config,
    hold_label,
    label_loss,
    mirror_batch,
)
from ldvrl_runtime.actions import Action
from ldvrl_runtime.detectors.model_files import sha256_file
from ldvrl_runtime.frames import FrameSpec, codes_to_input, normalize_bbox

runner = CliRunner(env={"COLUMNS": "250"})


@pytest.fixture(scope="module")
def teacher(tmp_path_factory):
    return toy_teacher(tmp_path_factory.mktemp("teacher"))


def _cfg(teacher, **kw) -> DistillConfig:
    return distill_config(teacher=str(teacher), **{"rounds": 1, "episodes_per_round": 2, "epochs": 1, **kw})


def _teacher_actions(teacher, codes, boxes):
    """The teacher's greedy actions computed here, straight from its loaded network."""
    agent, _ = load_model(teacher)
    frames = torch.from_numpy(codes_to_input(codes, SPEC))
    nbox = torch.from_numpy(np.stack([normalize_bbox(b, SPEC.width, SPEC.height) for b in boxes]).astype(np.float32))
    with torch.no_grad():
        return agent.q(frames, nbox).argmax(dim=1).numpy()


def test_a_run_writes_one_network_labelled_by_the_teacher_with_its_rounds(tmp_path, teacher):
    res = distill(_cfg(teacher, teacher_mix=0.25, seed=1), tmp_path / "d", progress=False)
    agent, rec = load_model(tmp_path / "d" / "model.pt")
    assert isinstance(agent.q, QNetwork)  # one network, not an ensemble
    assert rec["agent_config"]["ensemble_members"] == 1 and rec["agent_config"]["ensemble_mirror"] is False
    assert rec["derived_from"]["sha256"] == sha256_file(teacher)
    assert rec["episode"] == 4  # 2 rounds x 2 episodes
    rows = [json.loads(x) for x in (tmp_path / "d" / "rounds.jsonl").read_text().splitlines()]
    assert [r["round"] for r in rows] == [0, 1]
    assert rows[0]["teacher_mix"] == 1.0 and rows[0]["student_steps"] == 0  # round 0: the teacher flies it all
    assert rows[1]["teacher_mix"] == 0.25  # 0.25 ** 1, not the default 0.5
    assert rows[1]["states_trained"] == rows[0]["states"] + rows[1]["states"]  # the aggregate, not the last round
    for k, row in enumerate(rows):
        with np.load(tmp_path / "d" / "data" / f"round-{k:03d}.npz") as z:
            codes, boxes, labels = z["codes"], z["boxes"], z["labels"]
        assert len(labels) == row["states"]
        np.testing.assert_array_equal(labels, _teacher_actions(teacher, codes, boxes))
    assert res["states"] == rows[0]["states"] + rows[1]["states"]


def test_a_student_starts_from_the_member_its_seed_names(tmp_path, teacher):
    """init=member: seed 4 of 3 members starts from member 1; before any step its Q-values are that member's."""
    from ldvrl_bench.training.distill import _student_from

    agent, _ = load_model(teacher)
    student = _student_from(agent.q, distill_config(teacher=str(teacher), seed=4), SPEC)
    x, b = torch.rand(2, 2, 32, 32), torch.rand(2, 4)
    with torch.no_grad():
        torch.testing.assert_close(student(x, b), agent.q.members[1](x, b))
        assert not torch.allclose(student(x, b), agent.q.members[0](x, b))


def test_mirror_batch_flips_only_the_chosen_samples_and_keeps_a_symmetric_teachers_label(teacher):
    agent, _ = load_model(teacher)
    g = torch.Generator().manual_seed(3)
    frames, boxes = torch.rand(6, 2, 32, 32, generator=g), torch.rand(6, 4, generator=g) * 0.5
    with torch.no_grad():
        labels = agent.q(frames, boxes).argmax(dim=1)
    flip = torch.tensor([True, False, True, False, False, True])
    f2, b2, y2 = mirror_batch(frames, boxes, labels, flip)
    torch.testing.assert_close(f2[1], frames[1])
    torch.testing.assert_close(f2[0], torch.flip(frames[0], dims=(2,)))
    torch.testing.assert_close(b2[2], mirror_boxes(boxes[2:3])[0])
    right_left = torch.tensor([int(Action.MOVE_RIGHT), int(Action.TURN_LEFT), int(Action.HOVER)])
    _, _, mirrored = mirror_batch(frames[:3], boxes[:3], right_left, torch.tensor([True, True, True]))
    assert mirrored.tolist() == [int(Action.MOVE_LEFT), int(Action.TURN_RIGHT), int(Action.HOVER)]
    with torch.no_grad():  # the teacher votes on both mirror images: its action on a flipped state is y2
        assert agent.q(f2, b2).argmax(dim=1).tolist() == y2.tolist()


@pytest.mark.parametrize("w", [1.0, 3.0])
def test_the_loss_weighs_a_hover_label_by_hover_weight(w):
    """One Hover-labelled sample the student gets nearly right, one MoveForward sample at uniform scores: the
    batch loss is (w * l_hover + l_forward) / (w + 1), worked out here from the two cross-entropies."""
    logits = torch.zeros(2, 8)
    logits[0, int(Action.HOVER)] = 4.0
    labels = torch.tensor([int(Action.HOVER), int(Action.MOVE_FORWARD)])
    l_hover = -np.log(np.exp(4.0) / (np.exp(4.0) + 7.0))
    l_forward = np.log(8.0)
    expected = (w * l_hover + l_forward) / (w + 1.0)
    loss = label_loss(DistillConfig(hover_weight=w), 8)(logits, labels)
    assert float(loss) == pytest.approx(expected, rel=1e-6)
    with pytest.raises(ValueError, match="hover_weight=0.0"):
        DistillConfig(hover_weight=0.0)


@pytest.mark.parametrize(("label", "distance", "hold", "expected"), [
    (Action.MOVE_FORWARD, 3.99, 4.0, Action.HOVER),         # nearer than the hold distance: held
    (Action.MOVE_FORWARD, 4.0, 4.0, Action.MOVE_FORWARD),   # exactly at it: flies on (strictly nearer holds)
    (Action.MOVE_FORWARD, 2.5, 2.4, Action.MOVE_FORWARD),   # a non-default distance, target beyond it
    (Action.MOVE_FORWARD, 2.3, 2.4, Action.HOVER),
    (Action.TURN_LEFT, 1.0, 4.0, Action.TURN_LEFT),         # only MoveForward is ever changed
    (Action.MOVE_UP, 1.0, 4.0, Action.MOVE_UP),
    (Action.HOVER, 1.0, 4.0, Action.HOVER),
    (Action.MOVE_FORWARD, 0.1, 0.0, Action.MOVE_FORWARD),   # 0: the rule is off
    (Action.MOVE_FORWARD, None, 0.0, Action.MOVE_FORWARD),  # off: an env without distances is fine
])
def test_the_hold_rule_turns_only_a_near_move_forward_into_hover(label, distance, hold, expected):
    assert hold_label(int(label), distance, hold) == int(expected)


def test_the_hold_rule_needs_an_env_that_reports_distances_and_a_valid_distance(tmp_path, teacher):
    with pytest.raises(ValueError, match="target_distance_m"):
        hold_label(int(Action.MOVE_FORWARD), None, 4.0)
    with pytest.raises(ValueError, match="hold_distance_m=-1.0"):
        distill_config(["hold_distance_m=-1.0"])
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError, match=f"hold_distance_m={bad}"):
            DistillConfig(hold_distance_m=bad)
    with pytest.raises(ValueError, match="toy task does not"):  # the toy task has no target distance
        distill(_cfg(teacher, hold_distance_m=3.0), tmp_path / "toy", progress=False)


def _far_frame() -> np.ndarray:
    return np.full((72, 128), 20.0, dtype=np.float32)  # every pixel 20 m away


NO_BOX = np.zeros(4, dtype=np.float32)


@pytest.mark.parametrize(("depth_at", "reading", "box", "climb", "expected"), [
    ((36, 64), 2.0, NO_BOX, 2.5, Action.MOVE_UP),           # 2 m ahead in the window's middle: climb
    ((36, 64), 2.5, NO_BOX, 2.5, Action.TURN_LEFT),         # exactly at the threshold: not nearer, kept
    ((36, 64), 2.9, NO_BOX, 3.0, Action.MOVE_UP),           # a non-default threshold
    ((18, 42), 1.0, NO_BOX, 2.5, Action.MOVE_UP),           # the window's first row and column
    ((17, 42), 1.0, NO_BOX, 2.5, Action.TURN_LEFT),         # one row above the window: not ahead
    ((36, 85), 1.0, NO_BOX, 2.5, Action.TURN_LEFT),         # one column past it
    ((36, 64), 0.0, NO_BOX, 2.5, Action.TURN_LEFT),         # 0 m: a stereo hole, no reading
    ((36, 64), 1.0, np.array([60, 30, 70, 40], np.float32), 2.5, Action.TURN_LEFT),  # the target itself
    ((36, 64), 1.0, NO_BOX, 0.0, Action.TURN_LEFT),         # 0: the rule is off
])
def test_the_climb_rule_turns_any_label_into_move_up_only_for_a_near_reading_ahead(depth_at, reading, box, climb,
                                                                                    expected):
    depth = _far_frame()
    depth[depth_at] = reading
    assert climb_label(int(Action.TURN_LEFT), depth, box, climb) == int(expected)
    with pytest.raises(ValueError, match="climb_depth_m=-0.5"):
        distill_config(["climb_depth_m=-0.5"])


class _ForwardTeacher:
    """A teacher that always says MoveForward (so every Hover label is the hold rule's)."""

    channels_last = False

    def actions(self, frames, boxes):
        return np.full(len(frames), int(Action.MOVE_FORWARD), dtype=np.int64)


class _Distances(gym.Wrapper):
    """Records the target distance the env reports with each observation (reset and step)."""

    def __init__(self, env):
        super().__init__(env)
        self.seen: list[float] = []

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self.seen.append(info["target_distance_m"])
        return obs, info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        if not (term or trunc):
            self.seen.append(info["target_distance_m"])
        return obs, r, term, trunc, info


def test_collected_labels_in_the_tracking_env_hold_exactly_where_the_target_is_near():
    """Round 0 (the teacher flies) in the real tracking env: a state is labelled Hover exactly when the distance
    the env reported with it is under 6 m, MoveForward otherwise; both occur (the UAV closes in, holds, the target
    pulls away), and the round's ``held`` counts the changed labels."""
    env = _Distances(make_env("uav", {"n_obstacles": 4, "max_steps": 40, "success_steps": 40}, "depth"))
    spec = FrameSpec()
    cfg = DistillConfig(episodes_per_round=2, hold_distance_m=6.0)
    try:
        arrays, stats = _collect(cfg, 0, {None: env}, spec, _ForwardTeacher(), QNetwork(spec, NetworkConfig(), 8),
                                 None)
    finally:
        env.close()
    seen = np.array(env.seen)
    assert len(seen) == len(arrays["labels"])
    expected = np.where(seen < 6.0, int(Action.HOVER), int(Action.MOVE_FORWARD))
    np.testing.assert_array_equal(arrays["labels"], expected)
    assert 0 < stats["held"] < len(seen) and stats["held"] == int((seen < 6.0).sum())
    assert stats["climbs"] == 0  # the climb rule is off


def test_in_the_tracking_env_every_move_up_label_is_the_climb_rules():
    """A teacher that only flies forward, and a climb threshold (7.5 m) past the ground's nearest reading in the
    window at the start altitude (about 7 m): the rule fires, and every MoveUp label is one it made (the teacher
    never says MoveUp)."""
    env = make_env("uav", {"n_obstacles": 4, "max_steps": 40, "success_steps": 40}, "depth")
    spec = FrameSpec()
    try:
        arrays, stats = _collect(DistillConfig(episodes_per_round=2, climb_depth_m=7.5), 0, {None: env}, spec,
                                 _ForwardTeacher(), QNetwork(spec, NetworkConfig(), 8), None)
    finally:
        env.close()
    move_up = int((arrays["labels"] == int(Action.MOVE_UP)).sum())
    assert stats["climbs"] > 0 and move_up == stats["climbs"] and stats["held"] == 0


def test_a_killed_run_resumes_after_its_last_round_to_the_same_weights(tmp_path, teacher):
    cfg = _cfg(teacher, seed=2)
    distill(cfg, tmp_path / "whole", progress=False)
    distill(cfg, tmp_path / "killed", progress=False)
    killed = tmp_path / "killed"  # as if killed during round 1: its files of round 1 never written
    (killed / "checkpoints" / "round-001.pt").unlink()
    (killed / "data" / "round-001.npz").unlink()
    (killed / "model.pt").unlink()
    lines = (killed / "rounds.jsonl").read_text().splitlines()
    (killed / "rounds.jsonl").write_text(lines[0] + "\n")
    with pytest.raises(ValueError, match="already holds a distillation"):
        distill(cfg, killed, progress=False)  # without resume: refused, nothing overwritten
    distill(cfg, killed, resume=True, progress=False)
    a, _ = load_model(tmp_path / "whole" / "model.pt")
    b, _ = load_model(killed / "model.pt")
    for (name, t), (_, u) in zip(a.q.state_dict().items(), b.q.state_dict().items(), strict=True):
        assert torch.equal(t, u), name
    with pytest.raises(ValueError, match="another config"):
        distill(_cfg(teacher, seed=3), killed, resume=True, progress=False)


def test_a_folder_started_before_a_setting_existed_resumes_when_that_setting_is_at_its_default(tmp_path, teacher):
    """A run folder whose distill.json predates a setting (here climb_depth_m and hold_distance_m) is the same
    config as today's with those at their defaults, so it resumes; set to anything else, it is another config."""
    cfg = _cfg(teacher, seed=4)
    distill(cfg, tmp_path / "old", progress=False)
    record = json.loads((tmp_path / "old" / "distill.json").read_text())
    for name in ("climb_depth_m", "hold_distance_m"):
        del record["distill"][name]
    (tmp_path / "old" / "distill.json").write_text(json.dumps(record))
    distill(cfg, tmp_path / "old", resume=True, progress=False)  # accepted: nothing to redo
    with pytest.raises(ValueError, match="another config"):
        distill(_cfg(teacher, seed=4, climb_depth_m=2.5), tmp_path / "old", resume=True, progress=False)


def test_extra_conditions_fly_their_share_of_each_round_in_a_seeded_order():
    cfg = DistillConfig(episodes_per_round=10, extra_conditions=("on-path", "speed-2.5"), extra_fraction=0.3)
    settings = _episode_settings(cfg, 0)
    assert len(settings) == 10
    assert settings.count("on-path") == 2 and settings.count("speed-2.5") == 1 and settings.count(None) == 7
    assert _episode_settings(cfg, 0) == settings  # the same round: the same order
    assert sorted(map(str, _episode_settings(cfg, 1))) == sorted(map(str, settings))
    assert _episode_settings(DistillConfig(episodes_per_round=10), 0) == [None] * 10


@pytest.mark.parametrize(("overrides", "named"), [
    (["rounds=-1"], "rounds=-1"), (["teacher_mix=1.5"], "teacher_mix=1.5"), (["init=warm"], "init='warm'"),
    (['extra_conditions=["no-such"]'], "no-such"), (["extra_fraction=0.2"], "extra_fraction=0.2"),
    (["episodes_per_round=0"], "episodes_per_round=0"), (["learning_rate=0"], "learning_rate=0"),
    (["nope=1"], "'nope'"), (["epochs=two"], "epochs"),
])
def test_bad_settings_are_refused_by_name(overrides, named):
    with pytest.raises(ValueError, match=named.replace("[", r"\[").replace("(", r"\(")):
        distill_config(overrides)


def test_the_out_folder_is_never_taken_over(tmp_path, teacher):
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a distillation folder"):
        distill(_cfg(teacher), tmp_path / "busy", progress=False)
    assert (tmp_path / "busy" / "notes.txt").read_text() == "mine"


def test_agent_distill_cli_writes_the_model_and_refuses_bad_input_in_one_line(tmp_path, teacher):
    r = runner.invoke(app, ["agent", "distill", "--teacher", str(teacher), "--out", str(tmp_path / "c"), "--seed", "5",
                            "--set", "rounds=0", "--set", "episodes_per_round=1", "--set", "epochs=1"])
    assert r.exit_code == 0, r.output
    assert "1 rounds" in r.output and (tmp_path / "c" / "model.pt").is_file()
    assert json.loads((tmp_path / "c" / "distill.json").read_text())["distill"]["seed"] == 5
    for args, named in ((["--set", "rounds=x"], "rounds"), (["--teacher", str(tmp_path / "none.pt")], "none.pt"),
                        (["--set", "init=warm"], "init")):
        out = tmp_path / "bad"
        shutil.rmtree(out, ignore_errors=True)
        r = runner.invoke(app, ["agent", "distill", "--teacher", str(teacher), "--out", str(out), *args])
        assert r.exit_code == 2, r.output
        assert named in one_line_error(r)
