"""The dueling Q head (``QNetwork(dueling=True)``, DQN's ``--set dueling=true``)."""

import numpy as np
import pytest
import torch

from ldvrl_bench.agents.networks import BBOX_DIM, NetworkConfig, QNetwork, count_parameters
from ldvrl_runtime.frames import FrameSpec

SPEC = FrameSpec(width=32, height=32, n_frames=2)


def _set_linear(layer: torch.nn.Linear, bias: list[float]) -> None:
    with torch.no_grad():
        layer.weight.zero_()
        layer.bias.copy_(torch.tensor(bias))


def test_q_is_value_plus_advantage_minus_its_mean():
    net = QNetwork(SPEC, NetworkConfig(fc_dims=(16,)), n_actions=3, dueling=True)
    # linear streams with zero weights: A(s, .) = [1, 2, 6], V(s) = 10 for every input
    _set_linear(net.head[0], [1.0, 2.0, 6.0])
    assert net.value_head is not None
    _set_linear(net.value_head[0], [10.0])
    q = net(torch.rand(2, SPEC.channels, 32, 32), torch.rand(2, 4))
    # mean A = 3: Q = 10 + [1, 2, 6] - 3 = [8, 9, 13]
    torch.testing.assert_close(q, torch.tensor([[8.0, 9.0, 13.0]] * 2))


def test_the_value_stream_has_the_heads_hidden_layers_and_one_output():
    cfg = NetworkConfig(fc_dims=(16,), head_hidden=(8,))
    plain, duel = QNetwork(SPEC, cfg), QNetwork(SPEC, cfg, dueling=True)
    # value stream: (16 + 4) -> 8 -> 1 = (20 * 8 + 8) + (8 + 1) = 177 parameters more
    assert count_parameters(duel) - count_parameters(plain) == (16 + BBOX_DIM) * 8 + 8 + 8 + 1 == 177
    assert plain.value_head is None and not any(k.startswith("value_head") for k in plain.state_dict())


def test_off_builds_the_same_seeded_modules_as_before():
    """dueling=False draws no extra random numbers and adds no parameters: the seeded weights are those of
    a network built without the argument, and the state-dict keys of saved models are unchanged."""
    cfg = NetworkConfig(fc_dims=(16,), head_hidden=(8,))
    torch.manual_seed(3)
    a = QNetwork(SPEC, cfg)
    after_a = torch.rand(1)
    torch.manual_seed(3)
    b = QNetwork(SPEC, cfg, dueling=False)
    after_b = torch.rand(1)
    assert list(a.state_dict()) == list(b.state_dict())
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb)
    assert torch.equal(after_a, after_b)


def test_bf16_autocast_keeps_both_streams_in_float32():
    torch.manual_seed(0)
    net = QNetwork(SPEC, NetworkConfig(fc_dims=(16,), head_hidden=(8,)), dueling=True)
    f, b = torch.rand(2, SPEC.channels, 32, 32), torch.rand(2, 4)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        q = net(f, b)
    assert q.dtype == torch.float32


def test_a_dueling_network_exports_to_onnx_with_the_same_q_values(tmp_path):
    pytest.importorskip("onnxruntime")
    import onnxruntime as ort

    from ldvrl_bench.models.export import export_onnx_bytes

    torch.manual_seed(1)
    net = QNetwork(SPEC, NetworkConfig(fc_dims=(16,), head_hidden=(8,)), dueling=True).eval()
    sess = ort.InferenceSession(export_onnx_bytes(net, {}), providers=["CPUExecutionProvider"])
    f = np.random.default_rng(0).random((3, SPEC.channels, 32, 32), dtype=np.float32)
    b = np.array([[0.1, 0.2, 0.3, 0.4], [-1, -1, -1, -1], [0.5, 0.5, 0.6, 0.7]], np.float32)
    (q_onnx,) = sess.run(None, {"depth_frames": f, "bounding_box": b})
    with torch.no_grad():
        q_torch = net(torch.from_numpy(f), torch.from_numpy(b)).numpy()
    np.testing.assert_allclose(q_onnx, q_torch, rtol=1e-5, atol=1e-6)
