import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_runtime.frames import FrameSpec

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


def test_the_last_transition_is_evicted_when_its_slot_is_reused():
    rb = ReplayBuffer(1, SPEC, obs_slots=2)
    rb.start_episode(obs(0, 0))  # slot 0
    rb.add(1, 1.0, True, obs(0, 1))  # slot 1: the one transition, s = slot 0
    assert len(rb) == 1
    rb.start_episode(obs(1, 0))  # overwrites slot 0: the transition's s is gone, so is the transition
    assert len(rb) == 0
    rb.add(2, 2.0, False, obs(1, 1))
    b = rb.get(rb.transition_indices())
    assert b.rewards.tolist() == [2.0] and (b.bbox[0] * [16, 8, 16, 8]).tolist() == [1, 0, 2, 1]


def test_sampling_is_uniform_over_the_live_transitions_after_wrapping():
    rb = ReplayBuffer(8, SPEC, obs_slots=30)
    fill(rb, [5, 5, 3])  # 13 transitions into 8: the tail has wrapped to ring index 5
    live = rb.transition_indices()
    assert live.tolist() == [5, 6, 7, 0, 1, 2, 3, 4]
    b = rb.sample(1600, np.random.default_rng(0))
    counts = {int(i): int(n) for i, n in zip(*np.unique(b.indices, return_counts=True), strict=True)}
    assert set(counts) == set(live.tolist())  # every live transition, and nothing else, is drawn
    assert all(140 <= n <= 260 for n in counts.values())  # ~200 each (binomial sd 13; fixed seed)


def test_slot_eviction_when_episodes_are_very_short():
    rb = ReplayBuffer(10, SPEC, obs_slots=12)
    fill(rb, [1] * 20)  # every transition ends an episode: 2 slots per transition
    assert len(rb) == 6  # 12 slots hold 6 one-step episodes
    b = rb.get(rb.transition_indices())
    assert b.rewards.tolist() == [1401.0, 1501.0, 1601.0, 1701.0, 1801.0, 1901.0]
    np.testing.assert_allclose(b.next_bbox[:, 1] * SPEC.height, 1.0)


@pytest.mark.parametrize("max_depth", [12.5, 40.0])
def test_depth_is_stored_as_codes_over_the_specs_range(max_depth):
    """A non-default depth range: codes are rint(d / max_depth * 255), and the batch is code / 255."""
    spec = FrameSpec(width=16, height=8, n_frames=2, max_depth_m=max_depth)
    rb = ReplayBuffer(4, spec)
    depth = np.zeros((2, 8, 16), np.float32)
    depth[0] = 0.2 * max_depth  # -> 0.2 -> code 51
    depth[1, :4] = 0.5 * max_depth + 0.01  # just over half -> 127.5+ -> code 128
    depth[1, 4:] = 2 * max_depth  # beyond the range -> 1.0 -> code 255
    rb.start_episode({"depth_frames": depth, "bounding_box": np.full(4, -1, np.float32)})
    rb.add(0, 0.0, True, {"depth_frames": depth, "bounding_box": np.full(4, -1, np.float32)})
    assert rb.frames.dtype == np.uint8
    assert rb.frames[0, 0, 0, 0] == 51 and rb.frames[0, 1, 0, 0] == 128 and rb.frames[0, 1, 7, 15] == 255
    b = rb.get(rb.transition_indices())
    np.testing.assert_allclose(b.frames[0, 0], 51 / 255, rtol=1e-6)
    np.testing.assert_allclose(b.frames[0, 1, :4], 128 / 255, rtol=1e-6)
    np.testing.assert_allclose(b.frames[0, 1, 4:], 1.0)
    assert np.all(b.bbox == -1) and np.all(b.next_bbox == -1)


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
    with pytest.raises(ValueError, match=r"^action must be a finite float vector of shape \(8,\)"):
        rb.add(np.zeros(7), 1.0, False, obs(0, 2))
    with pytest.raises(ValueError, match=r"^action must be a finite float vector of shape \(8,\)"):
        rb.add(np.full(8, np.nan), 1.0, False, obs(0, 2))
    rb.add(a, 1.0, False, obs(0, 2))
    b = rb.sample(3, np.random.default_rng(0))
    assert b.actions.shape == (3, 8) and b.actions.dtype == np.float32
    with pytest.raises(ValueError, match="^batch_size must be >= 1, got 0$"):
        rb.sample(0, np.random.default_rng(0))


def test_default_slots_and_allocated_bytes():
    rb = ReplayBuffer(50, SPEC)
    assert rb.obs_slots == 56  # capacity + capacity // 10 + 1
    small = ReplayBuffer(10, SPEC)  # 12 slots of 2 x 8 x 16 uint8 frames and 4 float32 box values; 10 transitions
    # frames 12 * 256 = 3072, boxes 12 * 16 = 192, s_slot 10 * 8, actions 10 * 8 (int64), rewards 10 * 4, flags 10
    assert small.obs_slots == 12 and small.nbytes == 3072 + 192 + 80 + 80 + 40 + 10
    assert ReplayBuffer(10, SPEC, action_shape=(8,)).actions.shape == (10, 8)  # DDPG: float32 score vectors
    assert ReplayBuffer(10, SPEC, action_shape=(8,)).actions.dtype == np.float32
    assert len(ReplayBuffer(1, SPEC, obs_slots=2)) == 0  # the smallest buffer is valid
    assert small.frame_shape == (2, 8, 16)
    assert ReplayBuffer(2, FrameSpec(width=16, height=8, n_frames=2, input_kind="rgb")).frame_shape == (2, 8, 16, 3)


def test_batch_dtypes_and_indices():
    rb = ReplayBuffer(10, SPEC)
    fill(rb, [3])
    b = rb.get(np.array([2, 0]))
    assert b.indices.tolist() == [2, 0] and b.indices.dtype == np.int64
    assert b.actions.dtype == np.int64 and b.actions.tolist() == [3, 1]  # fill() stores action t % 8
    assert b.terminated.dtype == np.float32 and b.terminated.tolist() == [1.0, 0.0]
    assert b.rewards.dtype == np.float32 and b.frames.dtype == np.float32 and b.bbox.dtype == np.float32
    one = rb.sample(1, np.random.default_rng(0))  # a batch of one is a batch
    assert one.frames.shape == (1, 2, 8, 16) and one.indices.shape == (1,)


def test_bad_input_is_rejected_clearly():
    with pytest.raises(ValueError, match=r"^ReplayBuffer capacity must be an integer >= 1, got 0$"):
        ReplayBuffer(0, SPEC)
    with pytest.raises(ValueError, match=r"^ReplayBuffer capacity must be an integer >= 1, got True$"):
        ReplayBuffer(True, SPEC)
    with pytest.raises(ValueError, match=r"^ReplayBuffer obs_slots must be an integer >= 2, got 1$"):
        ReplayBuffer(4, SPEC, obs_slots=1)
    rb = ReplayBuffer(4, SPEC)
    with pytest.raises(ValueError, match="start_episode"):
        rb.add(0, 0.0, False, obs(0, 1))
    with pytest.raises(ValueError, match="^cannot sample from an empty replay buffer$"):
        rb.sample(2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="depth_frames"):
        rb.start_episode({"depth_frames": np.zeros((2, 8, 15), np.float32), "bounding_box": np.zeros(4)})
    rb.start_episode(obs(0, 0))
    with pytest.raises(ValueError, match=r"^action must be an integer id, got 1.5$"):
        rb.add(1.5, 0.0, False, obs(0, 1))
    with pytest.raises(ValueError, match=r"^action must be an integer id, got True$"):
        rb.add(True, 0.0, False, obs(0, 1))
    with pytest.raises(ValueError, match="reward"):
        rb.add(1, float("nan"), False, obs(0, 1))
    # an episode ends on termination and on truncation alike: the next add needs a new start_episode
    for terminated, truncated in ((True, False), (False, True)):
        rb.start_episode(obs(1, 0))
        rb.add(1, 0.0, terminated, obs(1, 1), truncated=truncated)
        with pytest.raises(ValueError, match=r"^ReplayBuffer\.add called with no open episode: "
                                             r"call start_episode\(obs\) first$"):
            rb.add(1, 0.0, False, obs(1, 2))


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
    whole = p.read_bytes()
    p.write_bytes(whole[:100])  # inside the header
    with pytest.raises(ValueError, match=r"^replay checkpoint file is corrupt or truncated: .*replay_frames.npy \("):
        ReplayBuffer(20, SPEC).load(tmp_path)
    p.write_bytes(whole[:-10])  # a whole header, 10 data bytes short
    with pytest.raises(ValueError, match=r"replay_frames.npy \(\d+ of \d+ data bytes\)$"):
        ReplayBuffer(20, SPEC).load(tmp_path)
    p.unlink()
    with pytest.raises(ValueError, match=r"^replay checkpoint file missing: .*replay_frames.npy$"):
        ReplayBuffer(20, SPEC).load(tmp_path)
    with pytest.raises(ValueError, match=r"has capacity=20, this buffer has 21$"):
        ReplayBuffer(21, SPEC).load(tmp_path)


def test_load_refuses_a_checkpoint_of_another_buffer_naming_what_differs(tmp_path):
    rb = ReplayBuffer(20, SPEC)
    fill(rb, [4, 5])
    rb.save(tmp_path)
    with pytest.raises(ValueError, match=r"has obs_slots=23, this buffer has 30$"):
        ReplayBuffer(20, SPEC, obs_slots=30).load(tmp_path)
    with pytest.raises(ValueError, match=r"has spec=.*'max_depth_m': 20.0.*, this buffer has .*'max_depth_m': 10.0"):
        ReplayBuffer(20, FrameSpec(width=16, height=8, n_frames=2, max_depth_m=10.0)).load(tmp_path)
    with pytest.raises(ValueError, match=r"has action_shape=\[\], this buffer has \[8\]$"):
        ReplayBuffer(20, SPEC, action_shape=(8,)).load(tmp_path)
    good_boxes = np.load(tmp_path / "replay_boxes.npy")
    np.save(tmp_path / "replay_boxes.npy", np.zeros((good_boxes.shape[0], 5), np.float32))  # the wrong row shape
    with pytest.raises(ValueError, match=r"replay_boxes.npy holds float32 \(11, 5\), expected float32 "
                                         r"\(<= 23, \*\(4,\)\)$"):
        ReplayBuffer(20, SPEC).load(tmp_path)
    np.save(tmp_path / "replay_boxes.npy", np.asfortranarray(good_boxes))  # column-major: not read as is
    with pytest.raises(ValueError, match=r"replay_boxes.npy holds float32 \(11, 4\)"):
        ReplayBuffer(20, SPEC).load(tmp_path)
    np.save(tmp_path / "replay_boxes.npy", good_boxes)
    np.save(tmp_path / "replay_rewards.npy", np.zeros(9, np.float64))  # the right length, the wrong dtype
    with pytest.raises(ValueError, match=r"replay_rewards.npy holds float64 \(9,\), expected float32"):
        ReplayBuffer(20, SPEC).load(tmp_path)
    (tmp_path / "replay_meta.json").write_text("{\"capacity\": 2")
    with pytest.raises(ValueError, match=r"^replay checkpoint file is corrupt or truncated: .*replay_meta.json"):
        ReplayBuffer(20, SPEC).load(tmp_path)
    (tmp_path / "replay_meta.json").unlink()
    with pytest.raises(ValueError, match=r"^replay checkpoint file missing: .*replay_meta.json$"):
        ReplayBuffer(20, SPEC).load(tmp_path)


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


# ------------------------------------------------------------------------------------ property: pairing
PSPEC = FrameSpec(width=64, height=64, n_frames=1, max_depth_m=10.0)


def _code(ep: int, step: int) -> int:
    return (7 * ep + step) % 251 + 1  # the uint8 code that identifies (episode, step) in the frames


def _pobs(ep: int, step: int) -> dict[str, np.ndarray]:
    depth = np.full((1, 64, 64), _code(ep, step) * 10.0 / 255, np.float32)  # a depth that is exactly that code
    return {"depth_frames": depth, "bounding_box": np.array([ep, step, ep + 1, step + 1], np.float32)}


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(capacity=st.integers(1, 25), extra_slots=st.integers(0, 30),
       episodes=st.lists(st.tuples(st.integers(1, 12), st.sampled_from(["terminated", "truncated", "open"])),
                         min_size=1, max_size=12),
       seed=st.integers(0, 2**16))
@example(capacity=1, extra_slots=0, episodes=[(1, "terminated"), (2, "open")], seed=0)  # size 1, 2 slots
def test_the_replay_pairs_each_s_with_its_own_s_prime_and_never_spans_episodes(capacity, extra_slots, episodes,
                                                                               seed):
    """Random episode lengths and ends, wrapping both rings: every live transition is exactly the one added,
    its s' the observation after its s in the same episode, and the live ones are the newest added."""
    rb = ReplayBuffer(capacity, PSPEC, obs_slots=max(2, capacity + extra_slots))
    added = []  # (episode, step of s', terminated) of every transition, in order
    observations = 0
    for ep, (length, end) in enumerate(episodes):
        rb.start_episode(_pobs(ep, 0))
        observations += 1
        if len(rb):  # the slot just written evicted every transition that used it: the rest still pair up
            live = rb.get(rb.transition_indices())
            assert np.array_equal(np.rint(live.next_bbox[:, 1] * 64), np.rint(live.bbox[:, 1] * 64) + 1)
            assert np.array_equal(np.rint(live.next_bbox[:, 0] * 64), np.rint(live.bbox[:, 0] * 64))
        for t in range(1, length + 1):
            last = t == length and end != "open"
            rb.add(ep * 8 + t % 8, float(1000 * ep + t), last and end == "terminated", _pobs(ep, t),
                   truncated=last and end == "truncated")
            added.append((ep, t, last and end == "terminated"))
            observations += 1
        if end == "open" and ep < len(episodes) - 1:
            rb.add(ep * 8 + (length + 1) % 8, float(1000 * ep + length + 1), False, _pobs(ep, length + 1),
                   truncated=True)  # an open episode is cut off (truncated) before the next one starts
            added.append((ep, length + 1, False))
            observations += 1
    assert rb.total_transitions == len(added)
    assert 1 <= len(rb) <= capacity
    if rb.obs_slots >= observations:  # no observation slot was ever reused: only the capacity limits
        assert len(rb) == min(capacity, len(added))
    for b in (rb.get(rb.transition_indices()), rb.sample(64, np.random.default_rng(seed))):
        ep_s, step_s = np.rint(b.bbox[:, 0] * 64).astype(int), np.rint(b.bbox[:, 1] * 64).astype(int)
        ep_n, step_n = np.rint(b.next_bbox[:, 0] * 64).astype(int), np.rint(b.next_bbox[:, 1] * 64).astype(int)
        assert np.array_equal(ep_s, ep_n) and np.array_equal(step_n, step_s + 1)  # same episode, next step
        assert np.array_equal(b.rewards, 1000 * ep_n + step_n)  # the transition's own reward ...
        assert np.array_equal(b.actions, ep_s * 8 + step_n % 8)  # ... and action
        codes_s = np.rint(b.frames[:, 0, 0, 0] * 255).astype(int)
        codes_n = np.rint(b.next_frames[:, 0, 0, 0] * 255).astype(int)
        assert codes_s.tolist() == [_code(e, s) for e, s in zip(ep_s, step_s, strict=True)]  # frames agree too
        assert codes_n.tolist() == [_code(e, s) for e, s in zip(ep_n, step_n, strict=True)]
        want_term = {(e, s): term for e, s, term in added}
        assert b.terminated.tolist() == [float(want_term[(e, s)]) for e, s in zip(ep_n, step_n, strict=True)]
    # the live transitions, oldest first, are the newest ones added (a suffix of the history, in order)
    live = rb.get(rb.transition_indices())
    got = list(zip(np.rint(live.next_bbox[:, 0] * 64).astype(int).tolist(),
                   np.rint(live.next_bbox[:, 1] * 64).astype(int).tolist(), strict=True))
    assert got == [(e, s) for e, s, _ in added[len(added) - len(rb):]]


def test_npy_format_2_files_load_too(tmp_path):
    rb = ReplayBuffer(20, SPEC)
    fill(rb, [4, 5])
    rb.save(tmp_path)
    with open(tmp_path / "replay_rewards.npy", "wb") as fh:  # numpy writes 2.0 headers for very wide dtypes
        np.lib.format.write_array(fh, rb.rewards[:9], version=(2, 0))
    rb2 = ReplayBuffer(20, SPEC)
    rb2.load(tmp_path)
    np.testing.assert_array_equal(rb2.rewards, rb.rewards)


def test_save_creates_missing_folders_and_a_reloaded_buffer_saves_only_its_filled_part(tmp_path):
    rb = ReplayBuffer(50, SPEC)
    fill(rb, [7, 9, 6])  # 25 observations
    rb.save(tmp_path / "a" / "b")
    rb2 = ReplayBuffer(50, SPEC)
    rb2.load(tmp_path / "a" / "b")
    rb2.save(tmp_path / "again")  # the written count travelled: 25 rows again, not all 56 slots
    assert np.load(tmp_path / "again" / "replay_frames.npy").shape == (25, 2, 8, 16)


@pytest.mark.parametrize("open_episode", [True, False])
def test_a_buffer_saved_mid_episode_continues_that_episode_after_load(tmp_path, open_episode):
    rb = ReplayBuffer(20, SPEC)
    rb.start_episode(obs(0, 0))
    rb.add(1, 1.0, False, obs(0, 1), truncated=not open_episode)
    rb.save(tmp_path)
    rb2 = ReplayBuffer(20, SPEC)
    rb2.load(tmp_path)
    if not open_episode:  # closed before the save: still closed after the load
        with pytest.raises(ValueError, match="no open episode"):
            rb2.add(2, 2.0, False, obs(0, 2))
        return
    for r in (rb, rb2):
        r.add(2, 2.0, True, obs(0, 2))
    b1, b2 = rb.get(rb.transition_indices()), rb2.get(rb2.transition_indices())
    np.testing.assert_array_equal(b1.next_bbox, b2.next_bbox)
    assert b2.rewards.tolist() == [1.0, 2.0] and (b2.bbox[1] * [16, 8, 16, 8]).tolist() == [0, 1, 1, 2]
