"""Checkpoints (``training/checkpoint.py``): every file is checked against the manifest's sizes before anything is
read, so a truncated (or grown) file is refused by name; a missing file or a bad LATEST pointer is named too."""

import json
import re
import shutil

import pytest

from ldvrl_bench.agents.dqn import DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.runs.config import RunConfig
from ldvrl_bench.training.checkpoint import latest_checkpoint
from ldvrl_bench.training.loop import train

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


def _tiny_parts():
    from ldvrl_bench.agents.dqn import DQNAgent
    from ldvrl_bench.agents.replay import ReplayBuffer
    from ldvrl_runtime.frames import FrameSpec

    spec = FrameSpec(width=32, height=32, n_frames=2)
    return DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), spec), ReplayBuffer(4, spec)


def _names(root):
    return sorted(p.name for p in root.glob("ckpt-*"))


def test_pruning_keeps_exactly_the_newest_keep_checkpoints(tmp_path):
    from ldvrl_bench.training.checkpoint import write_checkpoint

    agent, replay = _tiny_parts()
    # keep=2: after each write the newest 2 stay (old = the others; delete the first len(old) - 1 of them)
    for ep, want in [(1, ["ckpt-000001"]), (2, ["ckpt-000001", "ckpt-000002"]),
                     (3, ["ckpt-000002", "ckpt-000003"]), (4, ["ckpt-000003", "ckpt-000004"])]:
        write_checkpoint(tmp_path / "a", f"ckpt-{ep:06d}", agent, replay, {"episode": ep}, keep=2)
        assert _names(tmp_path / "a") == want
    # keep=3 with fewer checkpoints than that: nothing is pruned (max(0, 1 - 2) = 0)
    for ep in (1, 2):
        write_checkpoint(tmp_path / "b", f"ckpt-{ep:06d}", agent, replay, {"episode": ep}, keep=3)
    assert _names(tmp_path / "b") == ["ckpt-000001", "ckpt-000002"]
    assert json.loads((tmp_path / "b" / "LATEST").read_text()) == {"checkpoint": "ckpt-000002", "episode": 2}


def test_pruning_never_fails_a_write_and_never_follows_a_link_out_of_the_run(tmp_path):
    from ldvrl_bench.training.checkpoint import write_checkpoint

    agent, replay = _tiny_parts()
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "keep.txt").write_text("mine")
    root = tmp_path / "r"
    root.mkdir()
    (root / "ckpt-000000").symlink_to(outside, target_is_directory=True)  # rmtree refuses links: ignored
    write_checkpoint(root, "ckpt-000001", agent, replay, {"episode": 1}, keep=1)
    assert (outside / "keep.txt").read_text() == "mine"
    assert json.loads((root / "LATEST").read_text())["checkpoint"] == "ckpt-000001"


def test_every_pointer_and_manifest_fault_is_named_exactly(tmp_path, one_checkpoint):
    run, _, _ = one_checkpoint
    ckpts = tmp_path / "checkpoints"
    shutil.copytree(run / "checkpoints", ckpts)
    latest = ckpts / "LATEST"
    latest.write_text("{not json")
    with pytest.raises(ValueError, match=rf"^checkpoint pointer is corrupt or truncated: {latest} \("):
        latest_checkpoint(ckpts)
    for name in ("other", 5, "ckpt-1/../x"):  # no prefix (no slash), not a string, a path
        latest.write_text(json.dumps({"checkpoint": name, "episode": 1}))
        msg = f"checkpoint pointer is corrupt or truncated: {latest} (checkpoint {name!r})"
        with pytest.raises(ValueError, match="^" + re.escape(msg) + "$"):
            latest_checkpoint(ckpts)
    latest.write_text(json.dumps({"checkpoint": "ckpt-000001", "episode": 1}))
    manifest = ckpts / "ckpt-000001" / "manifest.json"
    manifest.write_text('{"files": ')
    with pytest.raises(ValueError, match=rf"^checkpoint file is corrupt or truncated: {manifest} \("):
        latest_checkpoint(ckpts)
    manifest.unlink()
    with pytest.raises(ValueError, match=rf"^checkpoint file missing: {manifest}$"):
        latest_checkpoint(ckpts)


@pytest.mark.parametrize("fname", ["agent.pt", "state.pt"])
def test_read_checkpoint_names_a_damaged_or_missing_torch_file_as_a_checkpoint_file(tmp_path, one_checkpoint,
                                                                                   fname):
    from ldvrl_bench.training.checkpoint import read_checkpoint

    run, _, cfg = one_checkpoint
    d = tmp_path / "ckpt"
    shutil.copytree(run / "checkpoints" / "ckpt-000001", d)
    from ldvrl_bench.agents.dqn import DQNAgent
    from ldvrl_bench.agents.replay import ReplayBuffer
    from ldvrl_runtime.frames import FrameSpec

    spec = FrameSpec(width=32, height=32, n_frames=2)
    agent, replay = DQNAgent(cfg, spec), ReplayBuffer(cfg.buffer_size, spec)
    (d / fname).write_bytes((d / fname).read_bytes()[:40])  # a zip cut short: torch cannot open it
    with pytest.raises(ValueError, match=rf"^checkpoint file is corrupt or truncated: {d / fname} \("):
        read_checkpoint(d, agent, replay)
    (d / fname).unlink()
    with pytest.raises(ValueError, match=rf"^checkpoint file missing: {d / fname}$"):
        read_checkpoint(d, agent, replay)
