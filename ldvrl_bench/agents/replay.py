"""Compact experience replay (paper 4.2, 4.9): each observation stored once, as uint8.

Layout:

* An **observation ring** of ``obs_slots`` slots holds every observation the agent has seen, in order:
  depth stacks as uint8 codes (:func:`ldvrl_runtime.frames.quantize_depth`, error <= max_depth/510 m,
  0.039 m at 20 m), RGB stacks as their uint8 pixels (lossless), boxes as float32 pixels.
* A **transition ring** of ``capacity`` entries holds (slot of s, a, r, terminated). The next state s'
  of a transition is always the slot right after s, so the s' of one transition *is* the s of the next
  (shared, stored once). The last observation of an episode is s' of its last transition and the s of
  no transition; a new episode starts in a fresh slot, so **no transition spans two episodes** and
  sampling cannot cross an episode boundary.
* Both rings wrap around, oldest first. Before an observation slot is overwritten, the transitions that
  use it are evicted (oldest first); with the default ``obs_slots = capacity * 1.1 + 1`` this only
  happens when more than 10 % of the stored transitions end an episode (episodes shorter than ~10
  steps on average), in which case the buffer briefly holds fewer than ``capacity`` transitions.

Memory for the paper's 10,000 transitions of 5x72x128 depth: 11,001 x 46,080 B = 507 MB of frames
(naive float32 (s, s') storage: 3.7 GB).

Observations go in through :func:`ldvrl_runtime.frames.obs_to_codes` and batches come out through
:func:`ldvrl_runtime.frames.codes_to_input` / ``normalize_bbox``: the same module as THE preprocessing
(``obs_to_arrays``) that acting, export and serving use, equal to it within the uint8 bound.

**n-step returns** (``n_step`` > 1, DQN's ``--set n_step=N``; default 1 = Algorithm 1's one-step
transitions, sampled exactly as before): a sampled transition t yields
R = r_t + gamma r_{t+1} + ... + gamma^(k-1) r_{t+k-1}, the bootstrap state s_{t+k} and
``discounts`` = gamma^k, where k <= n stops early at a stored terminal (no bootstrap: ``terminated``),
at the episode's end (time limit: bootstrap from its last s'), or at the newest stored step of the open
episode. Transitions follow each other in the ring exactly when the s of one is the slot after the s of
the other (a new episode starts in a fresh slot), so the sum never crosses an episode boundary. The
returns are uncorrected for the behaviour policy (as in Rainbow, Hessel et al. 2018).

Checkpoints (:meth:`ReplayBuffer.save`) hold only the filled part of each array: a run that has
stored 500 transitions writes ~23 MB, not the 507 MB of the whole preallocated ring. :meth:`load` reads
the files straight into the preallocated arrays (no second copy), so resuming does not double memory.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from ldvrl_runtime.frames import FrameSpec, codes_to_input, normalize_bbox, obs_to_codes

#: Arrays indexed by observation slot, and by transition-ring index.
_OBS_ARRAYS = ("frames", "boxes")
_TRANSITION_ARRAYS = ("s_slot", "actions", "rewards", "terminated")
_ARRAYS = _OBS_ARRAYS + _TRANSITION_ARRAYS


@dataclass
class Batch:
    """A sampled mini-batch, as the networks' normalised inputs (numpy, float32 unless noted).

    Attributes:
        frames: (B, C, H, W) in [0, 1], C = n_frames * channels_per_frame.
        bbox: (B, 4) normalised boxes (visible in [0, 1], missing -1).
        actions: (B,) int64 for discrete actions or (B, *action_shape) float32.
        rewards: (B,).
        terminated: (B,) float32, 1.0 where s' is terminal (no bootstrap).
        next_frames: like ``frames`` for s'.
        next_bbox: like ``bbox`` for s'.
        indices: (B,) int64 transition-ring indices (for tests and diagnostics).
        discounts: (B,) float32 gamma^k of the bootstrap from s' (an n-step replay: ``rewards`` are then
            the k-step discounted sums and s' the state k steps on); None for one-step transitions,
            whose discount is the agent's gamma.
    """

    frames: np.ndarray
    bbox: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    next_frames: np.ndarray
    next_bbox: np.ndarray
    indices: np.ndarray
    discounts: np.ndarray | None = None


class ReplayBuffer:
    """FIFO replay of ``capacity`` transitions with each observation stored once (see module doc).

    Usage: ``start_episode(obs)`` after every reset, then ``add(action, reward, terminated, next_obs,
    truncated)`` after every step; ``sample(batch_size, rng)`` draws uniformly from the stored
    transitions.

    Args:
        capacity: maximum number of transitions (paper: 10,000).
        spec: the observation frames (size, stack depth, depth or RGB, depth clip range).
        action_shape: () for a discrete action id (stored int64), (k,) for a float32 action vector
            (DDPG's 8 scores).
        obs_slots: observation slots; default ``capacity + capacity // 10 + 1``.
        n_step: sample n-step returns (see module doc); 1 = one-step transitions (Algorithm 1).
        gamma: the discount of the n-step sums (required, and only used, when ``n_step`` > 1).
    """

    def __init__(self, capacity: int, spec: FrameSpec, *, action_shape: tuple[int, ...] = (),
                 obs_slots: int | None = None, n_step: int = 1, gamma: float | None = None) -> None:
        if not isinstance(capacity, (int, np.integer)) or isinstance(capacity, bool) or capacity < 1:
            raise ValueError(f"ReplayBuffer capacity must be an integer >= 1, got {capacity!r}")
        if obs_slots is None:
            obs_slots = int(capacity) + int(capacity) // 10 + 1
        if not isinstance(obs_slots, (int, np.integer)) or obs_slots < 2:
            raise ValueError(f"ReplayBuffer obs_slots must be an integer >= 2, got {obs_slots!r}")
        if not isinstance(n_step, (int, np.integer)) or isinstance(n_step, bool) or n_step < 1:
            raise ValueError(f"ReplayBuffer n_step must be an integer >= 1, got {n_step!r}")
        if n_step > 1 and (gamma is None or not 0.0 <= gamma <= 1.0):
            raise ValueError(f"ReplayBuffer with n_step={n_step} needs a discount gamma in [0, 1], got {gamma!r}")
        self.capacity = int(capacity)
        self.obs_slots = int(obs_slots)
        self.n_step = int(n_step)
        self.gamma = None if gamma is None else float(gamma)
        self.spec = spec
        self.action_shape = tuple(int(v) for v in action_shape)
        frame_shape: tuple[int, ...] = (spec.n_frames, spec.height, spec.width)
        if spec.input_kind == "rgb":
            frame_shape = (*frame_shape, 3)
        self.frame_shape = frame_shape
        # np.zeros maps pages lazily: memory grows as the buffer fills (see `bench replay`).
        self.frames = np.zeros((self.obs_slots, *frame_shape), dtype=np.uint8)
        self.boxes = np.zeros((self.obs_slots, 4), dtype=np.float32)
        self.s_slot = np.zeros(self.capacity, dtype=np.int64)
        act_dtype = np.int64 if not self.action_shape else np.float32
        self.actions = np.zeros((self.capacity, *self.action_shape), dtype=act_dtype)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.terminated = np.zeros(self.capacity, dtype=np.bool_)
        self._obs_head = 0  # next observation slot to write
        self._tail = 0  # oldest live transition
        self._size = 0  # live transitions
        self._cur_slot = -1  # slot of the current (not yet terminal) observation; -1 = no open episode
        self.total_transitions = 0  # ever added
        self._obs_written = 0  # observations ever written (slots and transitions are written in order from 0)

    # ------------------------------------------------------------------------------------ writing

    def __len__(self) -> int:
        return self._size

    @property
    def nbytes(self) -> int:
        """Bytes the buffer's arrays hold (allocated size)."""
        return int(sum(getattr(self, name).nbytes for name in _ARRAYS))

    def _write_obs(self, obs: dict[str, np.ndarray]) -> int:
        codes, box = obs_to_codes(obs, self.spec)
        slot = self._obs_head
        # Evict the (oldest) transitions whose s or s' lives in the slot about to be overwritten.
        while self._size > 0:
            s = int(self.s_slot[self._tail])
            if s != slot and (s + 1) % self.obs_slots != slot:
                break
            self._tail = (self._tail + 1) % self.capacity
            self._size -= 1
        self.frames[slot] = codes
        self.boxes[slot] = box
        self._obs_head = (slot + 1) % self.obs_slots
        self._obs_written += 1
        return slot

    def start_episode(self, obs: dict[str, np.ndarray]) -> None:
        """Store the first observation of an episode (after ``env.reset``)."""
        self._cur_slot = self._write_obs(obs)

    def add(self, action: Any, reward: float, terminated: bool, next_obs: dict[str, np.ndarray],
            truncated: bool = False) -> None:
        """Store one transition from the current observation to ``next_obs``.

        Args:
            action: the stored action (int id, or a float vector of ``action_shape``).
            reward: the step's reward.
            terminated: True if ``next_obs`` is terminal (no bootstrapping from it).
            next_obs: the observation after the step.
            truncated: True if the episode ended for another reason (time limit); the next call must
                then be ``start_episode``.

        Raises:
            ValueError: if no episode is open, or the action/reward is malformed.
        """
        if self._cur_slot < 0:
            raise ValueError("ReplayBuffer.add called with no open episode: call start_episode(obs) first")
        a: Any
        if self.action_shape:
            a = np.asarray(action, dtype=np.float32)
            if a.shape != self.action_shape or not np.all(np.isfinite(a)):
                raise ValueError(f"action must be a finite float vector of shape {self.action_shape}, got {a!r}")
        else:
            if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
                raise ValueError(f"action must be an integer id, got {action!r}")
            a = np.int64(action)
        if not np.isfinite(reward):
            raise ValueError(f"reward must be finite, got {reward!r}")
        s = self._cur_slot
        nxt = self._write_obs(next_obs)
        if nxt != (s + 1) % self.obs_slots:  # pragma: no cover - guaranteed by sequential writes
            raise AssertionError("replay observation ring out of order")
        idx = (self._tail + self._size) % self.capacity
        if self._size == self.capacity:  # full: overwrite the oldest transition
            self._tail = (self._tail + 1) % self.capacity
            self._size -= 1
        self.s_slot[idx] = s
        self.actions[idx] = a
        self.rewards[idx] = np.float32(reward)
        self.terminated[idx] = bool(terminated)
        self._size += 1
        self.total_transitions += 1
        self._cur_slot = -1 if (terminated or truncated) else nxt

    # ----------------------------------------------------------------------------------- sampling

    def transition_indices(self) -> np.ndarray:
        """Ring indices of the live transitions, oldest first."""
        return (self._tail + np.arange(self._size)) % self.capacity

    def get(self, indices: np.ndarray) -> Batch:
        """The transitions at the given ring indices (must be live), as a Batch (n-step if ``n_step`` > 1)."""
        idx = np.asarray(indices, dtype=np.int64)
        if self.n_step > 1:
            return self._get_n_step(idx)
        s = self.s_slot[idx]
        n = (s + 1) % self.obs_slots
        w, h = self.spec.width, self.spec.height
        return Batch(
            frames=codes_to_input(self.frames[s], self.spec),
            bbox=normalize_bbox(self.boxes[s], w, h),
            actions=self.actions[idx].copy(),
            rewards=self.rewards[idx].copy(),
            terminated=self.terminated[idx].astype(np.float32),
            next_frames=codes_to_input(self.frames[n], self.spec),
            next_bbox=normalize_bbox(self.boxes[n], w, h),
            indices=idx,
        )

    def _n_step_ends(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each transition t at ``indices``: (ring index of the last transition summed, k, the k-step
        discounted reward sum in float64), stopping at a terminal, an episode's end or the newest step."""
        idx = np.asarray(indices, dtype=np.int64)
        gamma = float(self.gamma if self.gamma is not None else 1.0)
        pos = (idx - self._tail) % self.capacity  # place in the live, oldest-first order
        last = idx.copy()
        k = np.ones(len(idx), dtype=np.int64)
        ret = self.rewards[idx].astype(np.float64)
        alive = ~self.terminated[idx]
        for j in range(1, self.n_step):
            nxt = (last + 1) % self.capacity
            # the next ring entry continues the episode iff it is live and its s is the slot of our s'
            ok = alive & (pos + j < self._size) & (self.s_slot[nxt] == (self.s_slot[last] + 1) % self.obs_slots)
            ret += np.where(ok, gamma ** j * self.rewards[nxt].astype(np.float64), 0.0)
            last = np.where(ok, nxt, last)
            k += ok
            alive = ok & ~self.terminated[nxt]
        return last, k, ret

    def _get_n_step(self, idx: np.ndarray) -> Batch:
        last, k, ret = self._n_step_ends(idx)
        gamma = float(self.gamma if self.gamma is not None else 1.0)
        s = self.s_slot[idx]
        n = (self.s_slot[last] + 1) % self.obs_slots
        w, h = self.spec.width, self.spec.height
        return Batch(
            frames=codes_to_input(self.frames[s], self.spec),
            bbox=normalize_bbox(self.boxes[s], w, h),
            actions=self.actions[idx].copy(),
            rewards=ret.astype(np.float32),
            terminated=self.terminated[last].astype(np.float32),
            next_frames=codes_to_input(self.frames[n], self.spec),
            next_bbox=normalize_bbox(self.boxes[n], w, h),
            indices=idx,
            discounts=(gamma ** k.astype(np.float64)).astype(np.float32),
        )

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """Uniformly sample ``batch_size`` stored transitions (with replacement).

        Raises:
            ValueError: if the buffer is empty or ``batch_size`` < 1.
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        offsets = rng.integers(0, self._size, size=batch_size)
        return self.get((self._tail + offsets) % self.capacity)

    # ------------------------------------------------------------------------------ persistence

    def _filled(self) -> dict[str, int]:
        """Rows of each array that have ever been written (the rest is still the zeros of __init__)."""
        n_obs = min(self._obs_written, self.obs_slots)
        n_tr = min(self.total_transitions, self.capacity)
        return {**{k: n_obs for k in _OBS_ARRAYS}, **{k: n_tr for k in _TRANSITION_ARRAYS}}

    def _meta(self) -> dict[str, Any]:
        return {
            "capacity": self.capacity, "obs_slots": self.obs_slots, "spec": self.spec.to_dict(),
            "action_shape": list(self.action_shape), "obs_head": self._obs_head, "tail": self._tail,
            "size": self._size, "cur_slot": self._cur_slot, "total_transitions": self.total_transitions,
            "obs_written": self._obs_written,
        }

    def save(self, directory: str | os.PathLike[str]) -> dict[str, int]:
        """Write the filled part of the buffer to ``directory`` (one .npy per array + replay_meta.json).

        Returns:
            {file name: size in bytes} of the files written (for the checkpoint's manifest).
        """
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        sizes: dict[str, int] = {}
        for name, rows in self._filled().items():
            p = d / f"replay_{name}.npy"
            with open(p, "wb") as fh:  # a contiguous prefix view: written without a copy
                np.save(fh, getattr(self, name)[:rows], allow_pickle=False)
            sizes[p.name] = p.stat().st_size
        meta = d / "replay_meta.json"
        meta.write_text(json.dumps(self._meta()), encoding="utf-8")
        sizes[meta.name] = meta.stat().st_size
        return sizes

    def load(self, directory: str | os.PathLike[str]) -> None:
        """Restore the buffer saved by :meth:`save` into this (identically configured) buffer.

        Each file is read straight into the preallocated array (``readinto``, no temporary array), so
        peak memory is the buffer's own. Files of the whole array (checkpoints written before only the
        filled part was saved) load too.

        Raises:
            ValueError: naming the file, if a file is missing, truncated or does not match this buffer.
        """
        d = Path(directory)
        meta_p = d / "replay_meta.json"
        if not meta_p.is_file():
            raise ValueError(f"replay checkpoint file missing: {meta_p}")
        try:
            meta = json.loads(meta_p.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise ValueError(f"replay checkpoint file is corrupt or truncated: {meta_p} ({e})") from e
        mine = self._meta()
        for key in ("capacity", "obs_slots", "spec", "action_shape"):
            if meta.get(key) != mine[key]:
                raise ValueError(f"replay checkpoint {meta_p} has {key}={meta.get(key)!r}, "
                                 f"this buffer has {mine[key]!r}")
        for name in _ARRAYS:
            _read_npy_into(d / f"replay_{name}.npy", getattr(self, name))
        self._obs_head = int(meta["obs_head"])
        self._tail = int(meta["tail"])
        self._size = int(meta["size"])
        self._cur_slot = int(meta["cur_slot"])
        self.total_transitions = int(meta["total_transitions"])
        # older checkpoints (whole arrays, no count): every slot counts as written
        self._obs_written = int(meta.get("obs_written", self.obs_slots))


def _read_npy_into(path: Path, out: np.ndarray) -> int:
    """Read the .npy file ``path`` into the leading rows of ``out``; returns the rows read.

    Raises:
        ValueError: naming the file if it is missing, not a .npy of ``out``'s dtype and row shape, longer
            than ``out``, or truncated.
    """
    if not path.is_file():
        raise ValueError(f"replay checkpoint file missing: {path}")
    with open(path, "rb") as fh:
        try:
            version = np.lib.format.read_magic(fh)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                np.lib.format.read_array_header_2_0
            shape, fortran, dtype = read_header(fh)
        except (ValueError, EOFError, OSError, SyntaxError) as e:
            raise ValueError(f"replay checkpoint file is corrupt or truncated: {path} ({e})") from e
        if fortran or dtype != out.dtype or tuple(shape[1:]) != out.shape[1:] or not shape or shape[0] > len(out):
            raise ValueError(f"replay checkpoint file {path} holds {dtype} {tuple(shape)}, "
                             f"expected {out.dtype} (<= {len(out)}, *{out.shape[1:]})")
        rows = int(shape[0])
        view = memoryview(cast(Any, out[:rows])).cast("B")  # numpy's stubs do not declare the buffer protocol
        got = fh.readinto(view)
        if got != view.nbytes:
            raise ValueError(f"replay checkpoint file is corrupt or truncated: {path} "
                             f"({got} of {view.nbytes} data bytes)")
    return rows
