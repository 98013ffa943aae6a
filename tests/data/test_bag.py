"""``ldvrl-bench dataset bag``: the simulator flown by ldvrl-run's loop, written as a ROS 2 bag, replays exactly."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests: cli_output

from cli_output import one_line_error  # noqa: E402

from ldvrl_bench.cli import app as bench_app  # noqa: E402
from ldvrl_bench.data.bag import DEPTH_TOPIC, RGB_TOPIC, SEG_TOPIC, record_bag  # noqa: E402
from ldvrl_runtime.cli import app as run_app  # noqa: E402
from ldvrl_runtime.frames import FrameSpec  # noqa: E402
from ldvrl_runtime.io.base import Frame  # noqa: E402
from ldvrl_runtime.io.rosbag import ACTION_TOPIC, EPISODE_TOPIC, BagSource  # noqa: E402

runner = CliRunner()
MODEL = "weights/dqn.onnx"  # the shipped DQN export


@pytest.fixture(scope="module")
def one_episode(tmp_path_factory):
    out = tmp_path_factory.mktemp("bag") / "sim.mcap"
    return record_bag(MODEL, out, episodes=1, seed=0)


def test_the_bag_holds_every_frame_once_and_every_decision(one_episode):
    res = one_episode
    n = res["decisions"]
    assert n == res["episodes"][0]["length"] and n == len(res["actions"]) and n > 0
    # 5 frames per 0.5 s decision, each written once on each image topic; a start and an end event
    assert res["topics"] == {EPISODE_TOPIC: 2, DEPTH_TOPIC: 5 * n, RGB_TOPIC: 5 * n, SEG_TOPIC: 5 * n,
                             ACTION_TOPIC: n}
    assert res["episodes"][0]["env_seed"] == 1  # eval_env_seed(0, 0) = 2 * (0 + 0) + 1


def test_replaying_the_bag_takes_the_in_process_actions_on_every_decision(one_episode):
    res = one_episode
    out = runner.invoke(run_app, ["--model", MODEL, "--source", res["path"], "--json", "--no-progress"])
    assert out.exit_code == 0, out.output
    s = json.loads(out.output[out.output.index("{"):])
    assert s["agreement"] == 1.0 and s["compared_decisions"] == res["decisions"] == s["decisions"]
    assert s["outcomes"] == {res["episodes"][0]["outcome"]: 1} and s["outcomes_from"] == "recording"


def test_the_bag_frames_are_the_simulator_frames_on_the_0_1_s_grid(one_episode):
    src = BagSource(one_episode["path"], FrameSpec())
    src.select(("depth", "segmentation"))
    frames = [e for e in src if isinstance(e, Frame)][:10]
    np.testing.assert_allclose([f.timestamp_s for f in frames], np.arange(10) / 10, atol=1e-9)
    assert [f.decide for f in frames] == [False] * 4 + [True] + [False] * 4 + [True]
    assert frames[4].recorded_action == one_episode["actions"][0]
    assert set(np.unique(frames[4].seg).tolist()) <= {0, 1}  # the target's mask


def test_dataset_bag_refuses_bad_options_in_one_line(tmp_path):
    line = one_line_error(runner.invoke(bench_app, ["dataset", "bag", "--out", str(tmp_path / "b.mcap"),
                                                    "--depth-encoding", "8UC1"]))
    assert line == "error: depth encoding '8UC1' is not one of 32FC1, 16UC1"
    line = one_line_error(runner.invoke(bench_app, ["dataset", "bag", "--out", str(tmp_path / "b.mcap"),
                                                    "--model", str(tmp_path / "m.pt")]))
    assert "--model must be an exported .onnx policy" in line
    mine = tmp_path / "mine.mcap"
    mine.write_text("a user's file")
    line = one_line_error(runner.invoke(bench_app, ["dataset", "bag", "--out", str(mine)]))
    assert "exists; pass --force" in line and mine.read_text() == "a user's file"
    line = one_line_error(runner.invoke(bench_app, ["dataset", "bag", "--out", str(tmp_path / "dir"),
                                                    "--storage", "rosbag1"]))
    assert line == "error: bag storage 'rosbag1' is not one of mcap, sqlite3"
