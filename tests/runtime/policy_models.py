"""Hand-made ONNX policies for the runtime tests (built with onnx.helper; the runtime itself never imports onnx).

:func:`linear_policy_bytes` makes a model that follows the exported-policy contract exactly and whose
Q-values can be computed by hand::

    q = mean_over_pixels(frames) @ A + bbox @ B        (frames (N, C, H, W), bbox (N, 4))

Every argument can be bent to make a model that breaks one clause of the contract.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from ldvrl_runtime.actions import ActionSpeeds
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.policy import MODEL_FORMAT

SPEC = FrameSpec()


def metadata(spec: FrameSpec = SPEC, n_actions: int = 8, **overrides: str | None) -> dict[str, str]:
    """The contract's metadata; an override of None drops that key."""
    md = {"ldvrl.format": MODEL_FORMAT, "ldvrl.frame_spec": json.dumps(spec.to_dict()), "ldvrl.encoder": "stack",
          "ldvrl.n_actions": str(n_actions), "ldvrl.action_speeds": json.dumps(ActionSpeeds().__dict__),
          "ldvrl.algo": "dqn", "ldvrl.source_run": "tests/hand-made", "ldvrl.source_sha256": "0" * 64}
    for k, v in overrides.items():
        key = "ldvrl." + k
        if v is None:
            md.pop(key, None)
        else:
            md[key] = v
    return md


def linear_policy_bytes(A: np.ndarray | None = None, B: np.ndarray | None = None, *, spec: FrameSpec = SPEC,
                        n_out: int = 8, frames_name: str = "depth_frames", bbox_name: str = "bounding_box",
                        output_name: str = "q_values", input_channels: int | None = None,
                        meta: dict[str, str] | None = None) -> bytes:
    """A conforming (by default) policy graph; see the module docstring."""
    c = spec.channels if input_channels is None else input_channels
    A = np.zeros((c, n_out), np.float32) if A is None else np.asarray(A, np.float32)
    B = np.zeros((4, n_out), np.float32) if B is None else np.asarray(B, np.float32)
    nodes = [helper.make_node("ReduceMean", [frames_name], ["m"], axes=[2, 3], keepdims=0),
             helper.make_node("MatMul", ["m", "A"], ["qa"]),
             helper.make_node("MatMul", [bbox_name, "B"], ["qb"]),
             helper.make_node("Add", ["qa", "qb"], [output_name])]
    graph = helper.make_graph(
        nodes, "policy",
        [helper.make_tensor_value_info(frames_name, TensorProto.FLOAT, ["batch", c, spec.height, spec.width]),
         helper.make_tensor_value_info(bbox_name, TensorProto.FLOAT, ["batch", 4])],
        [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, ["batch", n_out])],
        initializer=[numpy_helper.from_array(A, "A"), numpy_helper.from_array(B, "B")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in (metadata(spec, n_out) if meta is None else meta).items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    return bytes(model.SerializeToString())


def steering_weights(spec: FrameSpec = SPEC) -> tuple[np.ndarray, np.ndarray]:
    """A, B of a policy whose action is known by hand.

    * q[3] (TurnLeft) = x1 of the normalised box: 0.25 for a box starting at column 32 of 128; -1 when missing.
    * q[6] (MoveForward) = 0.5 * mean normalised depth of the newest frame (0.5 when it is all at max range).
    So: a visible box at x1 = 32 px with a far newest frame -> q[6] = 0.5 > q[3] = 0.25 -> action 6; the same
    box with a near (0 m) newest frame -> q[6] = 0 < 0.25 -> action 3; no box and a near frame -> all <= 0,
    the first maximum (q[0] = 0) -> action 0.
    """
    A = np.zeros((spec.channels, 8), np.float32)
    A[spec.channels - 1, 6] = 0.5
    B = np.zeros((4, 8), np.float32)
    B[0, 3] = 1.0
    return A, B


def write_policy(path: Path, data: bytes | None = None) -> Path:
    """Write a policy file (the steering policy by default)."""
    path.write_bytes(linear_policy_bytes(*steering_weights()) if data is None else data)
    return path
