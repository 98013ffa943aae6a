import numpy as np
import pytest

from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_runtime.frames import FrameSpec, dequantize_to_input, normalize_depth, quantize_depth

SPEC = FrameSpec(width=16, height=8, n_frames=2)


def obs(episode: int, step: int, spec: FrameSpec = SPEC) -> dict[str, np.ndarray]:
    """An observation that encodes (episode, step): depth = step metres, box x1 = episode."""
    depth = np.full((spec.n_frames, spec.height, spec.width), float(step % 20), np.float32)
    return {"depth_frames": depth, "bounding_box": np.array([episode, step, episode + 1, step + 1], np.float32)}


def fill(rb: ReplayBuffer, lengths: list[int]) -> None:
    for ep, n in enumerate(lengths):
        rb.start_episode(obs(ep, 0))
        for t in range(1, n + 1):
            rb.add(t % 8, float(100 * ep + t), t == n, obs(ep, t))


def decode(rb: ReplayBuffer, slot: int) -> tuple[int, int]:
    return int(rb.boxes[slot, 0]), int(rb.boxes[slot, 1])


def test_observations_are_stored_once_and_shared_between_s_and_next_s():
    rb = ReplayBuffer(100, SPEC)
    fill(rb, [5, 3])
    assert len(rb) == 8
    # 8 transitions of 2 episodes use 8 + 2 observation slots, not 16
    assert rb._obs_head == 10
    idx = rb.transition_indices()
    for i, j in zip(idx[:-1], idx[1:], strict=True):
        s_i, s_j = rb.s_slot[i], rb.s_slot[j]
        if decode(rb, s_i)[0] == decode(rb, s_j)[0]:  # same episode: s' of i is s of i+1, same slot
            assert (s_i + 1) % rb.obs_slots == s_j
    b = rb.get(idx[:2])
    np.testing.assert_array_equal(b.next_frames[0], b.frames[1])
    np.testing.assert_array_equal(b.next_bbox[0], b.bbox[1])


def test_wrap_around_keeps_the_newest_transitions():
    rb = ReplayBuffer(6, SPEC, obs_slots=20)
    fill(rb, [4, 4, 4])  # 12 transitions into a capacity of 6
    assert len(rb) == 6 and rb.total_transitions == 12
    b = rb.get(rb.transition_indices())
    assert b.rewards.tolist() == [103.0, 104.0, 201.0, 202.0, 203.0, 204.0]  # oldest first
    assert b.terminated.tolist() == [0, 1, 0, 0, 0, 1]


def test_sampling_never_crosses_an_episode_boundary():
    rb = ReplayBuffer(50, SPEC, obs_slots=58)
    rng = np.random.default_rng(0)
    fill(rb, list(rng.integers(1, 9, size=40)))  # many short episodes, wrapping both rings
    b = rb.sample(4000, rng)
    ep_s, step_s = b.bbox[:, 0] * SPEC.width, b.bbox[:, 1] * SPEC.height
    ep_n, step_n = b.next_bbox[:, 0] * SPEC.width, b.next_bbox[:, 1] * SPEC.height
    np.testing.assert_allclose(ep_s, ep_n)
    np.testing.assert_allclose(step_n, step_s + 1)
    # reward encodes (episode, step of s'): consistent with s'
    np.testing.assert_allclose(b.rewards, 100 * np.round(ep_n) + np.round(step_n))


def test_slot_eviction_when_episodes_are_very_short():
    rb = ReplayBuffer(10, SPEC, obs_slots=12)
    fill(rb, [1] * 20)  # every transition ends an episode: 2 slots per transition
    assert len(rb) == 6  # 12 slots hold 6 one-step episodes
    b = rb.get(rb.transition_indices())
    assert b.rewards.tolist() == [1401.0, 1501.0, 1601.0, 1701.0, 1801.0, 1901.0]
    np.testing.assert_allclose(b.next_bbox[:, 1] * SPEC.height, 1.0)


def test_depth_is_quantised_within_the_stated_error():
    spec = FrameSpec(width=16, height=8, n_frames=2, max_depth_m=20.0)
    rb = ReplayBuffer(4, spec)
    depth = np.random.default_rng(1).uniform(0, 30, (2, 8, 16)).astype(np.float32)
    rb.start_episode({"depth_frames": depth, "bounding_box": np.full(4, -1, np.float32)})
    rb.add(0, 0.0, True, {"depth_frames": depth, "bounding_box": np.full(4, -1, np.float32)})
    assert rb.frames.dtype == np.uint8
    b = rb.get(rb.transition_indices())
    err_m = np.abs(b.frames[0] - normalize_depth(depth, 20.0)) * 20.0
    assert err_m.max() <= 20.0 / 510 + 1e-6
    np.testing.assert_array_equal(b.frames[0], dequantize_to_input(quantize_depth(depth, 20.0)))
    assert np.all(b.bbox == -1)


def test_rgb_frames_are_stored_losslessly_in_network_layout():
    spec = FrameSpec(width=16, height=8, n_frames=2, input_kind="rgb")
    rb = ReplayBuffer(4, spec)
    rgb = np.random.default_rng(2).integers(0, 256, (2, 8, 16, 3), dtype=np.uint8)
    o = {"rgb_frames": rgb, "bounding_box": np.zeros(4, np.float32)}
    rb.start_episode(o)
    rb.add(1, 0.5, False, o)
    b = rb.get(rb.transition_indices())
    assert b.frames.shape == (1, 6, 8, 16)
    np.testing.assert_allclose(b.frames[0, 3 + 1], rgb[1, :, :, 1] / 255.0, atol=1e-7)


def test_vector_actions_for_ddpg():
    rb = ReplayBuffer(4, SPEC, action_shape=(8,))
    rb.start_episode(obs(0, 0))
    a = np.linspace(-1, 1, 8).astype(np.float32)
    rb.add(a, 1.0, False, obs(0, 1))
    np.testing.assert_array_equal(rb.get(rb.transition_indices()).actions[0], a)
    with pytest.raises(ValueError, match="action"):
        rb.add(np.zeros(7), 1.0, False, obs(0, 2))


def test_bad_input_is_rejected_clearly():
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(0, SPEC)
    rb = ReplayBuffer(4, SPEC)
    with pytest.raises(ValueError, match="start_episode"):
        rb.add(0, 0.0, False, obs(0, 1))
    with pytest.raises(ValueError, match="empty"):
        rb.sample(2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="depth_frames"):
        rb.start_episode({"depth_frames": np.zeros((2, 8, 15), np.float32), "bounding_box": np.zeros(4)})
    rb.start_episode(obs(0, 0))
    with pytest.raises(ValueError, match="integer"):
        rb.add(1.5, 0.0, False, obs(0, 1))
    with pytest.raises(ValueError, match="reward"):
        rb.add(1, float("nan"), False, obs(0, 1))


def test_save_load_roundtrip_and_truncated_file(tmp_path):
    rb = ReplayBuffer(20, SPEC)
    fill(rb, [7, 9, 6])
    rb.save(tmp_path)
    rb2 = ReplayBuffer(20, SPEC)
    rb2.load(tmp_path)
    rng1, rng2 = np.random.default_rng(3), np.random.default_rng(3)
    b1, b2 = rb.sample(16, rng1), rb2.sample(16, rng2)
    np.testing.assert_array_equal(b1.frames, b2.frames)
    np.testing.assert_array_equal(b1.rewards, b2.rewards)
    # the restored buffer continues exactly like the original
    for r in (rb, rb2):
        r.start_episode(obs(9, 0))
        r.add(3, 9.0, False, obs(9, 1))
    assert rb._tail == rb2._tail and len(rb) == len(rb2)
    p = tmp_path / "replay_frames.npy"
    p.write_bytes(p.read_bytes()[:100])
    with pytest.raises(ValueError, match="replay_frames.npy"):
        ReplayBuffer(20, SPEC).load(tmp_path)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(21, SPEC).load(tmp_path)


def test_save_writes_only_the_filled_part_and_load_fills_the_preallocated_arrays(tmp_path):
    rb = ReplayBuffer(50, SPEC)  # 56 observation slots, 50 transitions
    fill(rb, [7, 9, 6])  # 22 transitions, 25 observations
    sizes = rb.save(tmp_path)
    frame_bytes = 2 * 8 * 16  # one uint8 observation (2 frames of 8x16)
    header = (tmp_path / "replay_frames.npy").stat().st_size - 25 * frame_bytes
    assert 0 < header <= 128  # the .npy header, then exactly the 25 written observations
    assert sizes["replay_frames.npy"] == 25 * frame_bytes + header
    assert np.load(tmp_path / "replay_s_slot.npy").shape == (22,)
    assert np.load(tmp_path / "replay_boxes.npy").shape == (25, 4)
    rb2 = ReplayBuffer(50, SPEC)
    arrays = {name: getattr(rb2, name) for name in ("frames", "boxes", "s_slot", "actions", "rewards", "terminated")}
    rb2.load(tmp_path)
    for name, arr in arrays.items():
        assert getattr(rb2, name) is arr  # read into the buffer's own arrays: no second copy
        np.testing.assert_array_equal(arr, getattr(rb, name))
    # after wrapping around, every slot is written and saved
    fill(rb, [30, 30])
    rb.save(tmp_path)
    assert np.load(tmp_path / "replay_frames.npy").shape[0] == rb.obs_slots
    assert np.load(tmp_path / "replay_actions.npy").shape[0] == 50


def test_load_accepts_whole_array_files_of_older_checkpoints(tmp_path):
    rb = ReplayBuffer(20, SPEC)
    fill(rb, [4, 5])
    rb.save(tmp_path)
    import json

    for name in ("frames", "boxes", "s_slot", "actions", "rewards", "terminated"):
        np.save(tmp_path / f"replay_{name}.npy", getattr(rb, name), allow_pickle=False)  # the whole array
    meta = json.loads((tmp_path / "replay_meta.json").read_text())
    del meta["obs_written"]
    (tmp_path / "replay_meta.json").write_text(json.dumps(meta))
    rb2 = ReplayBuffer(20, SPEC)
    rb2.load(tmp_path)
    b1, b2 = rb.sample(8, np.random.default_rng(0)), rb2.sample(8, np.random.default_rng(0))
    np.testing.assert_array_equal(b1.frames, b2.frames)
    np.testing.assert_array_equal(b1.actions, b2.actions)
    np.save(tmp_path / "replay_rewards.npy", np.zeros(21, np.float32))  # longer than the buffer
    with pytest.raises(ValueError, match="replay_rewards.npy"):
        ReplayBuffer(20, SPEC).load(tmp_path)
