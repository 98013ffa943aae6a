"""The policy interface: normalised network input in, action id (and Q-values) out.

Every policy that can fly the tracker (the ONNX Runtime one here, the torch agents in the toolkit)
answers the same two questions, so evaluation, benchmarks and ``ldvrl-run`` can swap them:

* ``q_values(frames, bbox) -> (n_actions,) float32``
* ``act(frames, bbox) -> int``: the greedy action, ``argmax(q_values)`` (ties: the lowest id)

Inputs are the *normalised* arrays of :func:`ldvrl_runtime.frames.obs_to_arrays`: frames float32
``(spec.channels, H, W)`` in [0, 1] and bbox float32 ``(4,)`` (visible box in [0, 1], missing = -1).

The exported model file (ONNX) contract, written by ``ldvrl-bench export`` and read by ``OnnxPolicy``:

* inputs ``depth_frames`` (or ``rgb_frames`` for RGB models) float32 ``(batch, channels, H, W)`` and
  ``bounding_box`` float32 ``(batch, 4)``; output ``q_values`` float32 ``(batch, n_actions)``; the
  batch axis is dynamic.
* metadata properties (strings; JSON where noted), keys in :data:`METADATA_KEYS`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

#: The value of ``ldvrl.format`` in an exported DQN.
MODEL_FORMAT = "ldvrl-bench dqn onnx v1"

#: Metadata properties of an exported policy, and what each holds.
METADATA_KEYS: dict[str, str] = {
    "ldvrl.format": f"the literal string {MODEL_FORMAT!r}",
    "ldvrl.frame_spec": "JSON FrameSpec.to_dict(): width, height, n_frames, max_depth_m, input_kind",
    "ldvrl.encoder": "'stack' or 'lstm'",
    "ldvrl.n_actions": "number of actions (decimal integer; 8 for the paper's table)",
    "ldvrl.action_speeds": "JSON ActionSpeeds fields the policy was trained with",
    "ldvrl.algo": "the training algorithm ('dqn' or 'ddpg')",
    "ldvrl.source_run": "the run directory or .pt file it was exported from",
    "ldvrl.source_sha256": "sha256 of that .pt model file",
}

FRAMES_INPUT = {"depth": "depth_frames", "rgb": "rgb_frames"}
BBOX_INPUT = "bounding_box"
Q_OUTPUT = "q_values"


@runtime_checkable
class Policy(Protocol):
    """What the tracker asks of a policy (see the module docstring for the array contract)."""

    @property
    def n_actions(self) -> int: ...

    def q_values(self, frames: np.ndarray, bbox: np.ndarray) -> np.ndarray: ...

    def act(self, frames: np.ndarray, bbox: np.ndarray) -> int: ...
