"""The mirror-symmetric Q-network (``QNetwork(mirror_symmetric=True)``, DQN's ``mirror_symmetric``)."""

import numpy as np
import pytest
import torch

from ldvrl_bench.agents.dqn import DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig, QNetwork, mirror_boxes
from ldvrl_runtime.actions import MIRRORED_ACTION, N_ACTIONS, ActionSpeeds
from ldvrl_runtime.frames import FrameSpec

SPEC = FrameSpec(width=32, height=32, n_frames=2)
CFG = NetworkConfig(fc_dims=(16,), head_hidden=(8,))


def _net(symmetric: bool, seed: int = 0) -> QNetwork:
    torch.manual_seed(seed)
    return QNetwork(SPEC, CFG, mirror_symmetric=symmetric).eval()


def test_the_mirror_table_swaps_right_and_left_and_keeps_the_rest():
    # MoveRight<->MoveLeft, TurnRight<->TurnLeft; up, down, forward, hover stay
    assert MIRRORED_ACTION == (1, 0, 3, 2, 4, 5, 6, 7)


def test_each_mirrored_action_commands_the_mirrored_velocity():
    """Mirroring the world negates sideways speed and yaw rate and keeps forward and vertical speed."""
    speeds = ActionSpeeds()
    for a in range(N_ACTIONS):
        c, m = speeds.command(a), speeds.command(MIRRORED_ACTION[a])
        assert (m.forward, m.right, m.up, m.yaw_right) == (c.forward, -c.right, c.up, -c.yaw_right)


def test_mirrored_boxes_by_hand():
    b = torch.tensor([[0.25, 0.1, 0.5, 0.6], [0.0, 0.0, 1.0, 1.0], [-1.0, -1.0, -1.0, -1.0]])
    torch.testing.assert_close(mirror_boxes(b), torch.tensor(
        [[0.5, 0.1, 0.75, 0.6], [0.0, 0.0, 1.0, 1.0], [-1.0, -1.0, -1.0, -1.0]]))


def test_symmetric_q_is_the_mean_of_the_network_and_its_mirror_image():
    plain, sym = _net(False), _net(True)
    result = sym.load_state_dict(plain.state_dict())  # strict: no extra or missing parameters
    assert not result.missing_keys and not result.unexpected_keys
    f = torch.rand(2, SPEC.channels, 32, 32, generator=torch.Generator().manual_seed(1))
    b = torch.tensor([[0.25, 0.1, 0.5, 0.6], [-1.0, -1.0, -1.0, -1.0]])
    f_mirror = f[..., torch.arange(31, -1, -1)]  # columns reversed by index, not torch.flip
    b_mirror = torch.tensor([[0.5, 0.1, 0.75, 0.6], [-1.0, -1.0, -1.0, -1.0]])
    with torch.no_grad():
        q, qm = plain(f, b), plain(f_mirror, b_mirror)
        want = 0.5 * (q + qm[:, [1, 0, 3, 2, 4, 5, 6, 7]])
        torch.testing.assert_close(sym(f, b), want)


def test_a_mirrored_state_gets_the_mirrored_q_values():
    sym = _net(True, seed=4)
    f = torch.rand(3, SPEC.channels, 32, 32, generator=torch.Generator().manual_seed(2))
    b = torch.tensor([[0.1, 0.2, 0.3, 0.4], [0.6, 0.0, 0.9, 0.5], [-1.0, -1.0, -1.0, -1.0]])
    with torch.no_grad():
        q = sym(f, b)
        q_of_mirror = sym(torch.flip(f, dims=(3,)), mirror_boxes(b))
    torch.testing.assert_close(q_of_mirror, q[:, [1, 0, 3, 2, 4, 5, 6, 7]])


def test_a_symmetric_scene_values_right_and_left_alike():
    sym = _net(True, seed=5)
    half = torch.rand(1, SPEC.channels, 32, 16, generator=torch.Generator().manual_seed(3))
    f = torch.cat([half, torch.flip(half, dims=(3,))], dim=3)  # left-right symmetric frames
    b = torch.tensor([[0.375, 0.2, 0.625, 0.7]])  # a centred box
    with torch.no_grad():
        q = sym(f, b)[0]
    assert q[0] == pytest.approx(float(q[1]), abs=1e-6) and q[2] == pytest.approx(float(q[3]), abs=1e-6)
    # the network without the average is not symmetric here (else the test above proves nothing)
    plain = _net(False, seed=5)
    with torch.no_grad():
        qp = plain(f, b)[0]
    assert abs(float(qp[0] - qp[1])) > 1e-4


def test_off_is_the_plain_network():
    plain, off = _net(False, seed=6), _net(False, seed=6)
    f, b = torch.rand(2, SPEC.channels, 32, 32), torch.rand(2, 4)
    with torch.no_grad():
        assert torch.equal(plain(f, b), off(f, b))
    assert not off.mirror_symmetric


def test_it_needs_the_eight_actions_of_table_1():
    with pytest.raises(ValueError, match="needs the 8 actions.*n_actions=3"):
        QNetwork(SPEC, CFG, n_actions=3, mirror_symmetric=True)


def test_the_dqn_option_must_be_a_bool_and_reaches_the_network():
    with pytest.raises(ValueError, match="DQNConfig.mirror_symmetric must be true or false, got 'yes'"):
        DQNConfig(mirror_symmetric="yes")  # type: ignore[arg-type]
    from ldvrl_bench.agents.dqn import DQNAgent

    assert DQNAgent(DQNConfig(mirror_symmetric=True), SPEC).q.mirror_symmetric
    assert not DQNAgent(DQNConfig(), SPEC).q.mirror_symmetric


def test_a_symmetric_network_exports_to_onnx_with_the_same_q_values():
    pytest.importorskip("onnxruntime")
    import onnxruntime as ort

    from ldvrl_bench.models.export import export_onnx_bytes

    net = _net(True, seed=7)
    sess = ort.InferenceSession(export_onnx_bytes(net, {}), providers=["CPUExecutionProvider"])
    f = np.random.default_rng(0).random((3, SPEC.channels, 32, 32), dtype=np.float32)
    b = np.array([[0.1, 0.2, 0.3, 0.4], [-1, -1, -1, -1], [0.5, 0.5, 0.6, 0.7]], np.float32)
    (q_onnx,) = sess.run(None, {"depth_frames": f, "bounding_box": b})
    (q_onnx_mirror,) = sess.run(None, {"depth_frames": np.ascontiguousarray(f[..., ::-1]),
                                       "bounding_box": mirror_boxes(torch.from_numpy(b)).numpy()})
    with torch.no_grad():
        q_torch = net(torch.from_numpy(f), torch.from_numpy(b)).numpy()
    np.testing.assert_allclose(q_onnx, q_torch, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(q_onnx_mirror, q_onnx[:, [1, 0, 3, 2, 4, 5, 6, 7]], rtol=1e-5, atol=1e-6)
