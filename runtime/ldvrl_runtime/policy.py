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

import json
import os
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ldvrl_runtime.actions import N_ACTIONS, ActionSpeeds
from ldvrl_runtime.configs import config_from_dict
from ldvrl_runtime.detectors.model_files import check_not_pointer, verify_model_file
from ldvrl_runtime.frames import FrameSpec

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


#: How to (re)create an exported policy, quoted in errors about a model file.
EXPORT_HINT = "ldvrl-bench export --run weights/dqn-depth-stack.pt --out {path}"
#: Suffixes of PyTorch model files (``train``'s model.pt, snapshots): refused with the export command.
TORCH_SUFFIXES = (".pt", ".pth")


class OnnxPolicy:
    """An exported Q-network on ONNX Runtime, built from the model file alone.

    Everything needed to fly the model travels in its metadata (:data:`METADATA_KEYS`): the frame
    spec, the encoder, the number of actions and the action speeds it was trained with, and where it
    came from. Loading checks the file against a ``manifest.json`` (or ``<file>.manifest.json``)
    beside it when there is one, then the graph's inputs and output against the contract of this
    module, then runs one zero input to prove the output shape; any mismatch is a one-line ValueError
    naming the problem, so a bad file fails on the ground, not in flight.

    Args:
        path: the ``.onnx`` file written by ``ldvrl-bench export``.
        intra_op_threads: ORT intra-op threads (1 by default: one decision is small, and a fixed count
            keeps latency independent of the machine's core count).
        allow_spinning: let idle ORT threads spin (off: leave the CPU to the flight stack).

    Raises:
        ValueError: the file is missing, empty, not ONNX, fails its checksum, lacks metadata, or its
            inputs, output or action count do not match the contract.
    """

    def __init__(self, path: str | os.PathLike[str], *, intra_op_threads: int = 1,
                 allow_spinning: bool = False) -> None:
        from ldvrl_runtime.ort_session import open_session, session_options  # lazy: it imports onnxruntime

        p = Path(path)
        hint = EXPORT_HINT.format(path=p)
        if not p.is_file():
            raise ValueError(f"model file not found: {p}; export one with `{hint}`")
        if p.stat().st_size == 0:
            raise ValueError(f"model file {p} is empty (0 bytes); export it again with `{hint}`")
        if p.suffix in TORCH_SUFFIXES:  # a training run's model: the runtime serves its ONNX export only
            raise ValueError(f"{p} is a PyTorch model; the runtime serves ONNX: export it first with "
                             f"`ldvrl-bench export --run {p} --out {p.with_suffix('.onnx')}`")
        check_not_pointer(p, "an ONNX model", hint)
        opts = session_options(intra_op_threads=intra_op_threads, allow_spinning=allow_spinning)
        self.file_check = verify_model_file(p, hint)
        self.session = open_session(p, opts)
        self.path = p
        self.intra_op_threads = intra_op_threads
        self.allow_spinning = bool(allow_spinning)
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        self._read_metadata()
        self._check_graph()

    # -- loading --------------------------------------------------------------------------------------
    def _read_metadata(self) -> None:
        p, meta = self.path, self.metadata
        missing = [k for k in METADATA_KEYS if k not in meta]
        if missing:
            raise ValueError(f"{p} lacks metadata {missing}: not a policy exported by ldvrl-bench "
                             f"(`{EXPORT_HINT.format(path=p)}`)")
        if meta["ldvrl.format"] != MODEL_FORMAT:
            raise ValueError(f"{p}: ldvrl.format is {meta['ldvrl.format']!r}, this runtime reads {MODEL_FORMAT!r}")

        def json_field(key: str) -> Any:
            try:
                return json.loads(meta[key])
            except json.JSONDecodeError as exc:
                raise ValueError(f"{p}: metadata {key} is not valid JSON ({exc})") from None

        self.spec: FrameSpec = config_from_dict(FrameSpec, json_field("ldvrl.frame_spec"), what=f"{p} ldvrl.frame_spec")
        self.speeds: ActionSpeeds = config_from_dict(ActionSpeeds, json_field("ldvrl.action_speeds"),
                                                     what=f"{p} ldvrl.action_speeds")
        try:
            n = int(meta["ldvrl.n_actions"])
        except ValueError:
            raise ValueError(f"{p}: ldvrl.n_actions must be an integer, got {meta['ldvrl.n_actions']!r}") from None
        if n != N_ACTIONS:
            raise ValueError(f"{p}: ldvrl.n_actions is {n}, but the action table (paper Table 1) has {N_ACTIONS}")
        self._n_actions = n
        self.encoder = meta["ldvrl.encoder"]
        if self.encoder not in ("stack", "lstm"):
            raise ValueError(f"{p}: ldvrl.encoder must be 'stack' or 'lstm', got {self.encoder!r}")
        self.algo = meta["ldvrl.algo"]
        self.source_run = meta["ldvrl.source_run"]
        self.source_sha256 = meta["ldvrl.source_sha256"]
        self.frames_input = FRAMES_INPUT[self.spec.input_kind]

    def _check_graph(self) -> None:
        p, spec = self.path, self.spec
        inputs = {i.name: i for i in self.session.get_inputs()}
        want = {self.frames_input, BBOX_INPUT}
        if set(inputs) != want:
            raise ValueError(f"{p}: inputs are {sorted(inputs)}, a {spec.input_kind} policy needs exactly "
                             f"{sorted(want)}")
        shapes = {self.frames_input: (spec.channels, spec.height, spec.width), BBOX_INPUT: (4,)}
        for name, tail in shapes.items():
            i = inputs[name]
            if i.type != "tensor(float)":
                raise ValueError(f"{p}: input {name} is {i.type}, the contract is tensor(float)")
            dims = list(i.shape)
            if len(dims) != 1 + len(tail) or any(isinstance(d, int) and d != w
                                                 for d, w in zip(dims[1:], tail, strict=True)):
                raise ValueError(f"{p}: input {name} has shape {list(i.shape)}, the contract is "
                                 f"[batch, {', '.join(map(str, tail))}] for frame spec {spec.to_dict()}")
        outputs = [o.name for o in self.session.get_outputs()]
        if outputs != [Q_OUTPUT]:
            raise ValueError(f"{p}: outputs are {outputs}, the contract is exactly [{Q_OUTPUT!r}]")
        frames = np.zeros((1, spec.channels, spec.height, spec.width), np.float32)
        try:
            no_box = np.full((1, 4), -1.0, np.float32)
            (q,) = self.session.run([Q_OUTPUT], {self.frames_input: frames, BBOX_INPUT: no_box})
        except Exception as exc:  # ORT's own exception types
            lines = str(exc).strip().splitlines() or [type(exc).__name__]
            raise ValueError(f"{p}: the model fails on a contract-shaped input: {lines[-1]}") from None
        q = np.asarray(q)
        if q.shape != (1, self._n_actions):
            raise ValueError(f"{p}: q_values has shape {list(q.shape)} for one input, the contract is "
                             f"[1, {self._n_actions}] (ldvrl.n_actions)")

    # -- the Policy protocol --------------------------------------------------------------------------
    @property
    def n_actions(self) -> int:
        return self._n_actions

    def q_values_batch(self, frames: np.ndarray, bbox: np.ndarray) -> np.ndarray:
        """Q-values of a batch: frames (B, channels, H, W), bbox (B, 4) -> (B, n_actions) float32."""
        spec = self.spec
        f = np.asarray(frames, dtype=np.float32)
        b = np.asarray(bbox, dtype=np.float32)
        want = (spec.channels, spec.height, spec.width)
        if f.ndim != 4 or f.shape[1:] != want:
            raise ValueError(f"frames must have shape (B, {', '.join(map(str, want))}), got {f.shape}")
        if b.shape != (f.shape[0], 4):
            raise ValueError(f"bbox must have shape ({f.shape[0]}, 4), got {b.shape}")
        (q,) = self.session.run([Q_OUTPUT], {self.frames_input: f, BBOX_INPUT: b})
        return np.asarray(q, dtype=np.float32)

    def q_values(self, frames: np.ndarray, bbox: np.ndarray) -> np.ndarray:
        return self.q_values_batch(np.asarray(frames)[None], np.asarray(bbox)[None])[0]

    def act(self, frames: np.ndarray, bbox: np.ndarray) -> int:
        return int(np.argmax(self.q_values(frames, bbox)))

    def describe(self) -> dict[str, Any]:
        """What a result file records about the policy."""
        return {"path": str(self.path), "sha256": self.file_check["sha256"], "encoder": self.encoder,
                "algo": self.algo, "frame_spec": self.spec.to_dict(), "n_actions": self._n_actions,
                "source_run": self.source_run, "source_sha256": self.source_sha256,
                "checked_against_manifest": bool(self.file_check["dir_manifest"] or self.file_check["sidecar"]),
                "intra_op_threads": self.intra_op_threads, "allow_spinning": self.allow_spinning}
