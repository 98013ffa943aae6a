"""THE preprocessing (issue 8, "one preprocessing"): the same observation through every path gives the
same network input: ``obs_to_arrays`` (acting, export, serving), the replay's stored-then-sampled batch
(within the uint8 bound) and the torch agent behind the runtime Policy interface."""

import numpy as np
import pytest
import torch

from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_runtime.frames import FrameSpec, codes_to_input, obs_to_arrays, obs_to_codes
from ldvrl_runtime.policy import Policy

SPEC = FrameSpec(width=64, height=36, n_frames=3)


def _obs(seed=0):
    rng = np.random.default_rng(seed)
    return {"depth_frames": rng.uniform(0, 25, (3, 36, 64)).astype(np.float32),
            "rgb_frames": rng.integers(0, 256, (3, 36, 64, 3), dtype=np.uint8),
            "bounding_box": np.array([16, 9, 32, 27], np.float32)}


def test_obs_to_arrays_by_hand():
    obs = _obs()
    frames, bbox = obs_to_arrays(obs, SPEC)
    assert frames.dtype == np.float32 and frames.shape == (3, 36, 64)
    # depth / 20 m, clipped to [0, 1]: 25 m -> 1.0
    np.testing.assert_allclose(frames, np.minimum(obs["depth_frames"] / 20.0, 1.0), rtol=1e-6)
    np.testing.assert_array_equal(bbox, np.array([16 / 64, 9 / 36, 32 / 64, 27 / 36], np.float32))
    _, missing = obs_to_arrays({**obs, "bounding_box": np.full(4, -1, np.float32)}, SPEC)
    np.testing.assert_array_equal(missing, [-1, -1, -1, -1])
    rgb, _ = obs_to_arrays(obs, FrameSpec(width=64, height=36, n_frames=3, input_kind="rgb"))
    assert rgb.shape == (9, 36, 64)  # frame-major channels: frame 1's R, G, B at 3, 4, 5
    np.testing.assert_array_equal(rgb[4], obs["rgb_frames"][1, :, :, 1] / np.float32(255.0))


def test_obs_to_arrays_rejects_bad_observations():
    good = {"depth_frames": np.zeros((3, 36, 64), np.float32), "bounding_box": np.zeros(4, np.float32)}
    with pytest.raises(ValueError, match="depth_frames"):
        obs_to_arrays({**good, "depth_frames": np.zeros((3, 36, 63), np.float32)}, SPEC)
    with pytest.raises(ValueError, match="rgb_frames"):
        obs_to_arrays(good, FrameSpec(width=64, height=36, n_frames=3, input_kind="rgb"))
    with pytest.raises(ValueError, match="bounding_box"):
        obs_to_arrays({"depth_frames": good["depth_frames"]}, SPEC)
    with pytest.raises(ValueError, match="shape"):
        obs_to_arrays({**good, "bounding_box": np.zeros(5, np.float32)}, SPEC)


@pytest.mark.parametrize("input_kind", ["depth", "rgb"])
def test_every_path_gives_the_same_input(input_kind):
    spec = FrameSpec(width=64, height=36, n_frames=3, input_kind=input_kind)
    obs, nxt = _obs(1), _obs(2)
    frames, bbox = obs_to_arrays(obs, spec)
    # the replay: stored as codes, sampled back as network input
    rb = ReplayBuffer(4, spec)
    rb.start_episode(obs)
    rb.add(3, 0.5, True, nxt)
    batch = rb.get(np.array([0]))
    bound = 1 / 510 + 1e-6 if input_kind == "depth" else 0.0  # half a uint8 step of the [0, 1] range
    assert np.max(np.abs(batch.frames[0] - frames)) <= bound
    assert np.max(np.abs(batch.next_frames[0] - obs_to_arrays(nxt, spec)[0])) <= bound
    np.testing.assert_array_equal(batch.bbox[0], bbox)
    codes, box = obs_to_codes(obs, spec)
    np.testing.assert_array_equal(codes_to_input(codes, spec), batch.frames[0])
    np.testing.assert_array_equal(box, obs["bounding_box"])
    # the torch agent behind the runtime Policy interface, fed the same arrays as from the observation
    torch.manual_seed(0)
    agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(16,))), spec)
    policy = agent.as_policy()
    assert isinstance(policy, Policy) and policy.n_actions == 8
    q = policy.q_values(frames, bbox)
    assert q.dtype == np.float32 and q.shape == (8,)
    np.testing.assert_array_equal(agent.q_values(obs), q)
    with torch.no_grad():
        direct = agent.q(torch.from_numpy(frames[None]), torch.from_numpy(bbox[None]))[0].numpy()
    np.testing.assert_allclose(q, direct, rtol=1e-5, atol=1e-6)
    assert policy.act(frames, bbox) == int(np.argmax(q)) == agent.greedy_action(obs)
