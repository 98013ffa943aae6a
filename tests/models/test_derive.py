"""`ldvrl_bench.models.derive.ensemble_member` and `ldvrl-bench agent member`: one member of a Q-ensemble written
as a plain single-network DQN model file."""

from __future__ import annotations

import pytest
import torch
from cli_output import one_line_error
from typer.testing import CliRunner

from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig, QEnsemble, QNetwork
from ldvrl_bench.cli import app
from ldvrl_bench.models.derive import ensemble_member, ensemble_models
from ldvrl_bench.runs.config import RunConfig
from ldvrl_bench.runs.model_files import load_model, save_model
from ldvrl_runtime.detectors.model_files import sha256_file
from ldvrl_runtime.frames import FrameSpec

SPEC = FrameSpec(width=32, height=32, n_frames=2)
runner = CliRunner(env={"COLUMNS": "250"})


def _seeded(path, seed: int, episode: int):
    """A tiny DQN of run ``seed`` with seeded random weights (its Q-values depend on the frames and the box)."""
    torch.manual_seed(seed)
    agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), SPEC)
    save_model(path, agent, RunConfig(env="toy", seed=seed), SPEC, episode=episode)
    return path


@pytest.fixture()
def ensemble(tmp_path):
    """A cautious mirrored ensemble of three seeded networks (as weights/dqn-ensemble.pt is built), and its sources."""
    srcs = [_seeded(tmp_path / f"s{k}.pt", seed=10 + k, episode=200 + 50 * k) for k in range(3)]
    ens = tmp_path / "ens.pt"
    ensemble_models(srcs, ens, rule="cautious", mirror=True)
    return ens, srcs


def _inputs():
    g = torch.Generator().manual_seed(123)
    return torch.rand(3, 2, 32, 32, generator=g), torch.rand(3, 4, generator=g)


@pytest.mark.parametrize("index", [0, 1, 2])
def test_a_written_member_has_the_q_values_of_that_member_inside_the_ensemble(tmp_path, ensemble, index):
    ens, srcs = ensemble
    ens_agent, _ = load_model(ens)
    assert isinstance(ens_agent.q, QEnsemble)
    frames, bbox = _inputs()
    with torch.no_grad():
        expected = ens_agent.q.members[index](frames, bbox)
        others = [ens_agent.q.members[k](frames, bbox) for k in range(3) if k != index]
    dst = tmp_path / f"member{index}.pt"
    info = ensemble_member(ens, index, dst)
    agent, rec = load_model(dst)
    assert type(agent.q) is QNetwork and not agent.q.mirror_symmetric
    with torch.no_grad():
        got = agent.q(frames, bbox)
    assert torch.equal(got, expected)
    assert all(not torch.allclose(got, o) for o in others)  # the members differ: the right one was taken
    # the member is its source model's network: the same Q-values as the seed's own file
    src_agent, _ = load_model(srcs[index])
    with torch.no_grad():
        assert torch.equal(src_agent.q(frames, bbox), got)
    cfg = rec["agent_config"]
    assert (cfg["ensemble_members"], cfg["ensemble_rule"], cfg["ensemble_mirror"]) == (1, "mean", False)
    assert not any(name.startswith("members.") for name in rec["policy"]["q"])
    assert rec["episode"] == 200 + 50 * index and rec["run_config"]["seed"] == 10 + index
    derived = rec["derived_from"]
    assert derived == info["derived_from"]
    assert derived["model"] == "ens.pt" and derived["sha256"] == sha256_file(ens) and derived["member"] == index
    assert derived["source"] == {"model": f"s{index}.pt", "sha256": sha256_file(srcs[index]),
                                 "episode": 200 + 50 * index, "seed": 10 + index}
    assert info["sha256"] == sha256_file(dst)


def test_an_index_outside_the_members_is_refused_by_name_and_nothing_is_written(tmp_path, ensemble):
    ens, _ = ensemble
    for bad in (3, -1):
        dst = tmp_path / f"bad{bad}.pt"
        with pytest.raises(ValueError, match=rf"^--index {bad} is out of range: .*ens.pt has 3 members, 0 to 2$"):
            ensemble_member(ens, bad, dst)
        assert not dst.exists()


def test_a_single_network_an_existing_out_and_the_source_itself_are_refused(tmp_path, ensemble):
    ens, srcs = ensemble
    with pytest.raises(ValueError, match=r"s0.pt is a single network, no ensemble"):
        ensemble_member(srcs[0], 0, tmp_path / "m.pt")
    mine = tmp_path / "mine.pt"
    mine.write_text("mine")
    with pytest.raises(ValueError, match="mine.pt exists"):
        ensemble_member(ens, 0, mine)
    assert mine.read_text() == "mine"
    ensemble_member(ens, 1, mine, force=True)
    assert load_model(mine)[1]["derived_from"]["member"] == 1
    with pytest.raises(ValueError, match="is the source model itself"):
        ensemble_member(ens, 0, ens, force=True)


def test_agent_member_cli_writes_the_member_and_refuses_bad_input_in_one_line(tmp_path, ensemble):
    ens, srcs = ensemble
    out = tmp_path / "last.pt"
    res = runner.invoke(app, ["agent", "member", str(ens), "--index", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "member 2 of" in res.output and "s2.pt, episode 300" in res.output
    assert load_model(out)[1]["derived_from"]["member"] == 2
    for bad in ("3", "-1"):
        line = one_line_error(runner.invoke(app, ["agent", "member", str(ens), "--index", bad,
                                                  "--out", str(tmp_path / "x.pt")]))
        assert f"--index {bad} is out of range" in line and "0 to 2" in line
    line = one_line_error(runner.invoke(app, ["agent", "member", str(srcs[1]), "--index", "0",
                                              "--out", str(tmp_path / "y.pt")]))
    assert "s1.pt is a single network, no ensemble" in line
    line = one_line_error(runner.invoke(app, ["agent", "member", str(ens), "--index", "0", "--out", str(out)]))
    assert f"--out {out} exists; pass --force" in line
    assert not (tmp_path / "x.pt").exists() and not (tmp_path / "y.pt").exists()
