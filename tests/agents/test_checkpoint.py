"""Checkpoints (``agents/checkpoint.py``): every file is checked against the manifest's sizes before anything is
read, so a truncated (or grown) file is refused by name; a missing file or a bad LATEST pointer is named too."""

import json
import shutil

import pytest

from ldvrl_bench.agents.checkpoint import latest_checkpoint
from ldvrl_bench.agents.dqn import DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.agents.training import RunConfig, train

TINY_ENV = {"width": 32, "height": 32, "n_frames": 2, "max_steps": 10, "success_steps": 8}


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
    run, rc, cfg = one_checkpoint
    shutil.copytree(run, tmp_path / "r")
    p = tmp_path / "r" / "checkpoints" / "ckpt-000001" / "replay_frames.npy"
    p.write_bytes(p.read_bytes()[:-100])
    longer = RunConfig(**{**rc.to_dict(), "episodes": 2})
    with pytest.raises(ValueError, match=rf"checkpoint file is truncated: {p} "):
        train(longer, cfg, tmp_path / "r", resume=True, progress=False)


def test_a_missing_checkpoint_file_or_pointer_is_named(tmp_path, one_checkpoint):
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
