"""Model files and checkpoints load without running code (torch.load(weights_only=True))."""

import json
import os

import pytest
import torch

from ldvrl_bench.agents.checkpoint import latest_checkpoint, read_checkpoint
from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
from ldvrl_bench.agents.model_io import load_model, load_torch_file, make_agent, save_model
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_bench.agents.training import RunConfig, train
from ldvrl_runtime.frames import FrameSpec

SPEC = FrameSpec(width=32, height=32, n_frames=2)
TINY_ENV = {"width": 32, "height": 32, "n_frames": 2, "max_steps": 10, "success_steps": 8}


class Payload:
    """Unpickling this creates a file: proof that code ran."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_model_file_with_a_reduce_payload_is_refused_not_executed(tmp_path):
    marker = tmp_path / "pwned"
    bad = tmp_path / "model.pt"
    torch.save({"algo": "dqn", "policy": {"q": Payload(str(marker))}}, bad)
    with pytest.raises(ValueError, match=r"model\.pt.*refused"):
        load_model(bad)
    assert not marker.exists()


def test_a_checkpoint_with_a_reduce_payload_is_refused_not_executed(tmp_path):
    rc = RunConfig(algo="dqn", episodes=1, seed=0, env="toy", env_kwargs=TINY_ENV, tensorboard=False)
    cfg = DQNConfig(learning_starts=10, buffer_size=50, batch_size=4, network=NetworkConfig(fc_dims=(8,)))
    train(rc, cfg, tmp_path / "r", progress=False)
    ck = latest_checkpoint(tmp_path / "r" / "checkpoints")
    marker = tmp_path / "pwned"
    state = ck / "state.pt"
    torch.save({"loop": Payload(str(marker)), "rng": {}}, state)
    # keep the manifest's size check satisfied: the payload must reach the unpickler
    m = json.loads((ck / "manifest.json").read_text())
    m["files"]["state.pt"] = os.path.getsize(state)
    (ck / "manifest.json").write_text(json.dumps(m))
    agent = make_agent("dqn", cfg, SPEC)
    with pytest.raises(ValueError, match=r"state\.pt.*refused"):
        read_checkpoint(latest_checkpoint(tmp_path / "r" / "checkpoints"), agent, ReplayBuffer(50, SPEC))
    assert not marker.exists()


def test_model_round_trip_and_clear_errors(tmp_path):
    agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), SPEC)
    p = tmp_path / "m.pt"
    save_model(p, agent, RunConfig(env="toy"), SPEC, episode=3, env_config={"width": 32})
    back, rec = load_model(p)
    assert rec["episode"] == 3 and rec["env_config"] == {"width": 32} and back.spec == SPEC
    for a, b in zip(agent.q.parameters(), back.q.parameters(), strict=True):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="missing"):
        load_torch_file(tmp_path / "nothing.pt")
    p.write_bytes(p.read_bytes()[:200])
    with pytest.raises(ValueError, match="corrupt or truncated"):
        load_model(p)
    torch.save({"algo": "dqn"}, p)
    with pytest.raises(ValueError, match="not an ldvrl-bench model"):
        load_model(p)
    with pytest.raises(ValueError, match="DQNConfig"):
        make_agent("ddpg", DQNConfig(), SPEC)


@pytest.fixture(scope="module")
def one_checkpoint(tmp_path_factory):
    """A finished 1-episode toy run (its checkpoint ckpt-000001) and its configs, copied fresh per test."""
    d = tmp_path_factory.mktemp("ckpt")
    rc = RunConfig(algo="dqn", episodes=1, seed=0, env="toy", env_kwargs=TINY_ENV, tensorboard=False,
                   checkpoint_every=1)
    cfg = DQNConfig(learning_starts=10, buffer_size=50, batch_size=4, network=NetworkConfig(fc_dims=(8,)))
    train(rc, cfg, d / "r", progress=False)
    return d / "r", rc, cfg


@pytest.mark.parametrize("fname", ["agent.pt", "state.pt", "replay_frames.npy", "replay_rewards.npy",
                                   "replay_meta.json"])
def test_a_truncated_checkpoint_file_is_refused_by_name_before_it_is_read(tmp_path, one_checkpoint, fname):
    import shutil

    run, _, _ = one_checkpoint
    ckpts = tmp_path / "checkpoints"
    shutil.copytree(run / "checkpoints", ckpts)
    p = ckpts / "ckpt-000001" / fname
    size = p.stat().st_size
    p.write_bytes(p.read_bytes()[: size - 7])  # 7 bytes short: small enough that a reader might not notice
    with pytest.raises(ValueError) as info:
        latest_checkpoint(ckpts)
    assert str(info.value) == f"checkpoint file is truncated: {p} ({size - 7} bytes, expected {size})"
    # a file that grew is refused the same way (the manifest records exact sizes)
    p.write_bytes(b"\0" * (size + 3))
    with pytest.raises(ValueError, match=rf"truncated: {p} \({size + 3} bytes, expected {size}\)"):
        latest_checkpoint(ckpts)


def test_resume_from_a_truncated_replay_names_the_file(tmp_path, one_checkpoint):
    import shutil

    run, rc, cfg = one_checkpoint
    shutil.copytree(run, tmp_path / "r")
    p = tmp_path / "r" / "checkpoints" / "ckpt-000001" / "replay_frames.npy"
    p.write_bytes(p.read_bytes()[:-100])
    longer = RunConfig(**{**rc.to_dict(), "episodes": 2})
    with pytest.raises(ValueError, match=rf"checkpoint file is truncated: {p} "):
        train(longer, cfg, tmp_path / "r", resume=True, progress=False)


def test_a_missing_checkpoint_file_or_pointer_is_named(tmp_path, one_checkpoint):
    import shutil

    run, _, _ = one_checkpoint
    ckpts = tmp_path / "checkpoints"
    shutil.copytree(run / "checkpoints", ckpts)
    assert latest_checkpoint(ckpts) == ckpts / "ckpt-000001"
    (ckpts / "ckpt-000001" / "replay_actions.npy").unlink()
    with pytest.raises(ValueError, match=rf"checkpoint file missing: {ckpts / 'ckpt-000001' / 'replay_actions.npy'}$"):
        latest_checkpoint(ckpts)
    (ckpts / "LATEST").write_text(json.dumps({"checkpoint": "../elsewhere", "episode": 1}))
    with pytest.raises(ValueError, match=r"checkpoint pointer is corrupt or truncated: .*LATEST"):
        latest_checkpoint(ckpts)
    (ckpts / "LATEST").unlink()
    with pytest.raises(ValueError, match="no checkpoint to resume from: .*LATEST does not exist"):
        latest_checkpoint(ckpts)
