import pytest
import torch

from ldvrl_bench.agents.networks import (
    Critic,
    DeterministicActor,
    GaussianActor,
    LSTMEncoder,
    NetworkConfig,
    QNetwork,
    algorithm_networks,
    conv_output_shape,
    count_parameters,
    model_size_table,
)
from ldvrl_runtime.frames import FrameSpec


def conv_params(c_in: int) -> int:
    # 16@5x5, 32@3x3, 64@3x3 (weights + biases)
    return (16 * c_in * 25 + 16) + (32 * 16 * 9 + 32) + (64 * 32 * 9 + 64)


def fc_params(dims):
    return sum(a * b + b for a, b in zip(dims[:-1], dims[1:], strict=True))


FLAT = 64 * 6 * 13  # conv output of a 72x128 frame: 17x31 -> 8x15 -> 6x13


def test_paper_conv_output_size():
    assert conv_output_shape((72, 128), NetworkConfig().conv_layers) == (6, 13)


@pytest.mark.parametrize("kind,c_in", [("depth", 5), ("rgb", 15)])
def test_frame_stack_qnetwork_shapes_and_parameter_count(kind, c_in):
    spec = FrameSpec(input_kind=kind)
    q = QNetwork(spec, NetworkConfig())
    out = q(torch.rand(3, spec.channels, 72, 128), torch.rand(3, 4))
    assert out.shape == (3, 8)
    expected = conv_params(c_in) + fc_params([FLAT, 512, 256, 128]) + (132 * 8 + 8)
    assert count_parameters(q) == expected
    assert q.encoder.out_dim == 128


@pytest.mark.parametrize("kind,c_in", [("depth", 1), ("rgb", 3)])
def test_lstm_encoder_shapes_and_parameter_count(kind, c_in):
    spec = FrameSpec(input_kind=kind)
    net = QNetwork(spec, NetworkConfig(encoder="lstm"))
    assert isinstance(net.encoder, LSTMEncoder)
    assert net(torch.rand(2, spec.channels, 72, 128), torch.rand(2, 4)).shape == (2, 8)
    lstm = 4 * (256 * 128 + 128 * 128 + 2 * 128)
    expected = conv_params(c_in) + fc_params([FLAT, 512, 256]) + lstm + (132 * 8 + 8)
    assert count_parameters(net) == expected
    assert net.encoder(torch.rand(2, spec.channels, 72, 128)).shape == (2, 128)


def test_lstm_encoder_sees_frame_order():
    torch.manual_seed(0)
    spec = FrameSpec()
    enc = LSTMEncoder(spec, NetworkConfig(encoder="lstm"))
    x = torch.rand(1, 5, 72, 128)
    assert not torch.allclose(enc(x), enc(x.flip(1)))


def test_heads_shapes_and_ranges():
    spec = FrameSpec(width=64, height=36)
    cfg = NetworkConfig(head_hidden=(32,))
    f, b = torch.rand(4, 5, 36, 64), torch.rand(4, 4)
    a = DeterministicActor(spec, cfg)(f, b).detach()
    assert a.shape == (4, 8) and float(a.abs().max()) <= 1.0
    assert Critic(spec, cfg)(f, b, a).shape == (4,)
    mean, log_std = (t.detach() for t in GaussianActor(spec, cfg)(f, b))
    assert mean.shape == log_std.shape == (4, 8)
    assert float(log_std.min()) >= -20 and float(log_std.max()) <= 2


def test_other_frame_sizes_and_too_small_frames():
    small = FrameSpec(width=32, height=32, n_frames=3)
    q = QNetwork(small, NetworkConfig())
    assert q(torch.rand(1, 3, 32, 32), torch.rand(1, 4)).shape == (1, 8)
    with pytest.raises(ValueError, match="too small"):
        QNetwork(FrameSpec(width=16, height=16), NetworkConfig())


def test_network_config_validation():
    with pytest.raises(ValueError, match="encoder"):
        NetworkConfig(encoder="gru")
    with pytest.raises(ValueError, match="fc_dims"):
        NetworkConfig(fc_dims=())
    with pytest.raises(ValueError, match="conv_layers"):
        NetworkConfig(conv_layers=((16, 0, 4),))
    cfg = NetworkConfig(encoder="lstm", head_hidden=(64,))
    assert NetworkConfig.from_dict(cfg.to_dict()) == cfg


def test_fig12_counts_every_network():
    rows = {r["algo"]: r for r in model_size_table()}
    spec, cfg = FrameSpec(), NetworkConfig()
    q = count_parameters(QNetwork(spec, cfg))
    actor = count_parameters(DeterministicActor(spec, cfg))
    critic = count_parameters(Critic(spec, cfg))
    gauss = count_parameters(GaussianActor(spec, cfg))
    assert rows["dqn"]["total_parameters"] == 2 * q
    assert rows["ddpg"]["total_parameters"] == 2 * (actor + critic)
    assert rows["td3"]["total_parameters"] == 2 * (actor + 2 * critic)
    assert rows["sac"]["total_parameters"] == gauss + 4 * critic
    assert rows["dqn"]["n_networks"] == 2 and rows["ddpg"]["n_networks"] == 4
    assert rows["td3"]["n_networks"] == 6 and rows["sac"]["n_networks"] == 5
    assert rows["dqn"]["size_mb"] == pytest.approx(2 * q * 4 / 1e6)
    sizes = [rows[a]["total_parameters"] for a in ("dqn", "ddpg", "sac", "td3")]
    assert sizes == sorted(sizes)  # DQN is the smallest (the paper's point)
    with pytest.raises(ValueError, match="algo"):
        algorithm_networks("ppo", spec, cfg)
