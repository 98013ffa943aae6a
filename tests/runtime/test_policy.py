"""OnnxPolicy: built from the model file alone; every bad model file is a one-line ValueError naming the problem."""

from __future__ import annotations

import json

import numpy as np
import pytest
from policy_models import SPEC, linear_policy_bytes, metadata, steering_weights, write_policy

from ldvrl_runtime.actions import ActionSpeeds
from ldvrl_runtime.detectors.model_files import sha256_file
from ldvrl_runtime.policy import OnnxPolicy, Policy


def _frames(depth_norm: float) -> np.ndarray:
    return np.full((SPEC.channels, SPEC.height, SPEC.width), depth_norm, np.float32)


BOX_AT_32 = np.array([32 / 128, 0.25, 0.5, 0.75], np.float32)  # normalised; x1 = 32 px
NO_BOX = np.full(4, -1.0, np.float32)


def test_a_conforming_model_reads_its_contract_and_gives_the_hand_computed_actions(tmp_path):
    p = OnnxPolicy(write_policy(tmp_path / "dqn.onnx"))
    assert isinstance(p, Policy)
    assert p.spec == SPEC and p.n_actions == 8 and p.encoder == "stack" and p.algo == "dqn"
    assert p.speeds == ActionSpeeds()
    assert p.source_run == "tests/hand-made"
    q = p.q_values(_frames(1.0), BOX_AT_32)
    assert q.shape == (8,) and q.dtype == np.float32
    np.testing.assert_allclose(q, [0, 0, 0, 0.25, 0, 0, 0.5, 0], atol=1e-6)
    assert p.act(_frames(1.0), BOX_AT_32) == 6
    assert p.act(_frames(0.0), BOX_AT_32) == 3
    assert p.act(_frames(0.0), NO_BOX) == 0  # all <= 0: ties go to the lowest id
    batch = p.q_values_batch(np.stack([_frames(1.0), _frames(0.0)]), np.stack([BOX_AT_32, NO_BOX]))
    np.testing.assert_allclose(batch[:, 3], [0.25, -1.0], atol=1e-6)
    assert p.describe()["sha256"] == sha256_file(tmp_path / "dqn.onnx")


def test_argmax_ties_go_to_the_lowest_action_id(tmp_path):
    """The contract's tie rule, on ties away from id 0 (where "first" and "lowest" and "0" would all agree)."""
    p = OnnxPolicy(write_policy(tmp_path / "dqn.onnx"))
    # steering model: q[6] = 0.5 * 0.5 (newest frame at half range) = 0.25 = q[3] = x1 (exact in float32): 3, not 6
    q = p.q_values(_frames(0.5), BOX_AT_32)
    assert q[3] == q[6] == np.float32(0.25) and p.act(_frames(0.5), BOX_AT_32) == 3
    # q[2] = q[5] = q[7] = x1 = 0.25, every other 0: the first of the three, 2
    B = np.zeros((4, 8), np.float32)
    B[0, [2, 5, 7]] = 1.0
    tied = OnnxPolicy(write_policy(tmp_path / "tied.onnx", linear_policy_bytes(None, B)))
    np.testing.assert_array_equal(tied.q_values(_frames(0.0), BOX_AT_32), [0, 0, 0.25, 0, 0, 0.25, 0, 0.25])
    assert tied.act(_frames(0.0), BOX_AT_32) == 2
    # a missing box (-1) makes those three -1: the five zeros tie, lowest id 0
    assert tied.act(_frames(0.0), NO_BOX) == 0
    B[0, [2, 5, 7]] = -1.0  # now a missing box makes them +1: 2 again
    neg = OnnxPolicy(write_policy(tmp_path / "neg.onnx", linear_policy_bytes(None, B)))
    assert neg.act(_frames(0.0), NO_BOX) == 2


def test_input_of_the_wrong_shape_is_a_clear_error(tmp_path):
    p = OnnxPolicy(write_policy(tmp_path / "dqn.onnx"))
    with pytest.raises(ValueError, match=r"frames must have shape \(B, 5, 72, 128\)"):
        p.q_values(np.zeros((4, 72, 128), np.float32), BOX_AT_32)
    with pytest.raises(ValueError, match=r"bbox must have shape \(1, 4\)"):
        p.q_values(_frames(0.0), np.zeros(3, np.float32))


def _bad(tmp_path, data: bytes, name: str = "bad.onnx") -> str:
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(ValueError) as info:
        OnnxPolicy(path)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


A, B = steering_weights()


def test_missing_file(tmp_path):
    with pytest.raises(ValueError, match=r"model file not found: .*nope.onnx; export one with `ldvrl-bench export"):
        OnnxPolicy(tmp_path / "nope.onnx")


def test_a_torch_model_is_answered_with_the_export_command(tmp_path):
    pt = tmp_path / "model.pt"
    pt.write_bytes(b"PK\x03\x04 a torch zip")
    with pytest.raises(ValueError) as err:
        OnnxPolicy(pt)
    assert str(err.value) == (f"{pt} is a PyTorch model; the runtime serves ONNX: export it first with "
                              f"`ldvrl-bench export --run {pt} --out {tmp_path / 'model.onnx'}`")


def test_empty_file(tmp_path):
    assert "is empty (0 bytes)" in _bad(tmp_path, b"")


def test_not_onnx(tmp_path):
    msg = _bad(tmp_path, b"this is not a protobuf model at all" * 10)
    assert msg.startswith("ONNX Runtime could not load") and "bad.onnx" in msg


def test_wrong_input_names(tmp_path):
    msg = _bad(tmp_path, linear_policy_bytes(A, B, frames_name="frames"))
    assert "inputs are ['bounding_box', 'frames']" in msg and "['bounding_box', 'depth_frames']" in msg


def test_wrong_input_shape(tmp_path):
    msg = _bad(tmp_path, linear_policy_bytes(np.zeros((3, 8), np.float32), B, input_channels=3))
    assert "input depth_frames has shape ['batch', 3, 72, 128]" in msg and "[batch, 5, 72, 128]" in msg


def test_wrong_number_of_actions_in_the_graph(tmp_path):
    # metadata says 8, the graph outputs 7 Q-values
    msg = _bad(tmp_path, linear_policy_bytes(np.zeros((5, 7), np.float32), np.zeros((4, 7), np.float32), n_out=7,
                                             meta=metadata(n_actions=8)))
    assert "q_values has shape [1, 7] for one input, the contract is [1, 8]" in msg


def test_wrong_number_of_actions_in_the_metadata(tmp_path):
    msg = _bad(tmp_path, linear_policy_bytes(A, B, meta=metadata(n_actions=7)))
    assert "ldvrl.n_actions is 7, but the action table (paper Table 1) has 8" in msg


def test_wrong_output_name(tmp_path):
    assert "outputs are ['q']" in _bad(tmp_path, linear_policy_bytes(A, B, output_name="q"))


def test_missing_metadata(tmp_path):
    msg = _bad(tmp_path, linear_policy_bytes(A, B, meta=metadata(frame_spec=None, source_sha256=None)))
    assert "lacks metadata ['ldvrl.frame_spec', 'ldvrl.source_sha256']" in msg


def test_no_metadata_at_all(tmp_path):
    assert "lacks metadata ['ldvrl.format'" in _bad(tmp_path, linear_policy_bytes(A, B, meta={}))


def test_wrong_format_and_unreadable_metadata(tmp_path):
    assert "ldvrl.format is 'something else'" in _bad(tmp_path, linear_policy_bytes(A, B, meta=metadata(
        format="something else")))
    assert "ldvrl.frame_spec is not valid JSON" in _bad(tmp_path, linear_policy_bytes(A, B, meta=metadata(
        frame_spec="{width: 128")))
    msg = _bad(tmp_path, linear_policy_bytes(A, B, meta=metadata(frame_spec=json.dumps({"widht": 128}))))
    assert "widht" in msg


def test_checksum_mismatch_against_the_manifest_beside_it(tmp_path):
    path = write_policy(tmp_path / "dqn.onnx")
    (tmp_path / "manifest.json").write_text(json.dumps({"files": {"dqn.onnx": {"sha256": "ab" * 32}}}))
    with pytest.raises(ValueError, match=r"dqn.onnx: sha256 .* does not match .*manifest.json \(ababababab"):
        OnnxPolicy(path)
    # the right sha256 loads, and the policy says it was checked
    (tmp_path / "manifest.json").write_text(json.dumps({"files": {"dqn.onnx": {"sha256": sha256_file(path)}}}))
    assert OnnxPolicy(path).describe()["checked_against_manifest"] is True


def test_checksum_mismatch_against_the_sidecar(tmp_path):
    path = write_policy(tmp_path / "dqn.onnx")
    (tmp_path / "dqn.onnx.manifest.json").write_text(json.dumps({"sha256": "cd" * 32}))
    with pytest.raises(ValueError, match=r"does not match its sidecar dqn.onnx.manifest.json"):
        OnnxPolicy(path)


def test_a_git_lfs_pointer_says_how_to_fetch_it(tmp_path):
    msg = _bad(tmp_path, b"version https://git-lfs.github.com/spec/v1\noid sha256:abc\nsize 123\n")
    assert "is a git-LFS pointer" in msg and "git lfs pull" in msg and "ldvrl-bench export" in msg
