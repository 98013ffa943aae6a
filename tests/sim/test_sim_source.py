"""The simulator source: ldvrl-run's closed loop takes exactly the actions the toolkit's episode runner takes."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "runtime"))  # the hand-made ONNX policies
from policy_models import write_policy  # noqa: E402

from ldvrl_bench.sim import EnvConfig, TrackingEnv  # noqa: E402
from ldvrl_bench.sim.episodes import ObservationPolicy, run_episode  # noqa: E402
from ldvrl_bench.sim.source import SimSource, make_sim_source  # noqa: E402
from ldvrl_runtime.actions import ActionSpeeds, VelocityCommand  # noqa: E402
from ldvrl_runtime.cli import app  # noqa: E402
from ldvrl_runtime.detectors import SegMaskDetector  # noqa: E402
from ldvrl_runtime.frames import FrameSpec  # noqa: E402
from ldvrl_runtime.io import ActionLog, EpisodeEnd, EpisodeStart, Frame, source_factory  # noqa: E402
from ldvrl_runtime.pipeline import Tracker, serve  # noqa: E402
from ldvrl_runtime.policy import OnnxPolicy  # noqa: E402
from ldvrl_runtime.seeds import eval_env_seed  # noqa: E402


def test_the_sim_source_is_registered_under_the_entry_point():
    assert source_factory("sim") is make_sim_source


def test_closed_loop_actions_and_outcome_equal_the_episode_runner_on_the_same_seed(tmp_path):
    policy = OnnxPolicy(write_policy(tmp_path / "p.onnx"))
    seed = eval_env_seed(0, 0)
    taken: list[int] = []
    obs_policy = ObservationPolicy(policy, policy.spec)

    def logged(obs):
        a = obs_policy(obs)
        taken.append(a)
        return a

    env = TrackingEnv(EnvConfig(), obs_mode="depth")
    reference = run_episode(env, logged, seed)
    env.close()

    source = SimSource([seed], policy.spec, policy.speeds)
    tracker = Tracker(None, policy, policy.spec, policy.speeds)
    sink = ActionLog()
    records = serve(source, tracker, sink, detector_for=lambda ev: SegMaskDetector(target_id=ev.target_id))
    assert sink.actions == taken
    assert records[0]["outcome"] == reference["outcome"] and records[0]["length"] == reference["length"]
    assert records[0]["decisions"] == reference["length"] and records[0]["env_seed"] == seed
    assert source.missing_commands == 0 and sum(tracker.faults.values()) == 0


def test_the_sim_source_yields_n_frames_per_step_on_the_env_clock_and_hovers_without_a_command():
    source = SimSource([5], FrameSpec(), ActionSpeeds(), {"max_steps": 2, "success_steps": 2})
    events = list(source)  # nobody actuates: every step is a Hover
    assert isinstance(events[0], EpisodeStart) and events[0].env_seed == 5 and events[0].target_id is not None
    frames = [e for e in events if isinstance(e, Frame)]
    assert [f.timestamp_s for f in frames[:6]] == [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
    assert [f.decide for f in frames[:5]] == [False] * 4 + [True]
    assert frames[0].depth_m.shape == (72, 128) and frames[0].rgb.shape == (72, 128, 3)
    assert frames[0].seg.dtype == np.int32
    end = events[-1]
    # hovering 2 steps keeps the car (driving away at 1.5 m/s from 8.75 m) in view: 2 visible steps = success,
    # which wins over the time limit reached on the same step
    assert isinstance(end, EpisodeEnd) and (end.length, end.outcome, end.success) == (2, "success", True)
    assert source.missing_commands == 2


def test_a_command_outside_the_action_table_is_refused():
    source = SimSource([1], FrameSpec(), ActionSpeeds())
    with pytest.raises(ValueError, match="flies the 8 actions of Table 1"):
        source.actuate(VelocityCommand(1.0, 1.0, 0.0, 0.0))


def test_ldvrl_run_flies_the_simulator_by_default(tmp_path):
    model = write_policy(tmp_path / "p.onnx")
    res = CliRunner().invoke(app, ["--model", str(model), "--episodes", "1", "--json", "--no-progress"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["episodes"] == 1 and out["outcomes_from"] == "closed_loop" and out["config"]["seeds"] == [0]
    # the same episode as the toolkit's runner on evaluation seed 0's first env seed
    policy = OnnxPolicy(model)
    env = TrackingEnv(EnvConfig(), obs_mode="depth")
    try:
        reference = run_episode(env, ObservationPolicy(policy, policy.spec), eval_env_seed(0, 0))
    finally:
        env.close()
    assert out["outcomes"] == {reference["outcome"]: 1} and out["mean_length"] == reference["length"]
    assert out["success_rate"] == float(reference["success"]) and out["agreement"] is None
    assert out["decisions"] == out["mean_length"] == out["stages"]["total"]["n"]
