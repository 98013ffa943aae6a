"""Model files and checkpoints load without running code (torch.load(weights_only=True))."""

import json
import os

import pytest
import torch
from table_networks import constant_q_model

from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.agents.registry import make_agent
from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_bench.runs.config import RunConfig
from ldvrl_bench.runs.model_files import load_model, load_torch_file, save_model
from ldvrl_bench.training.checkpoint import latest_checkpoint, read_checkpoint
from ldvrl_bench.training.loop import train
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



@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_a_model_with_non_finite_weights_is_refused_at_load_naming_the_first_bad_tensor(tmp_path, bad):
    """Two tensors poisoned (the third and the last of the state dict): the error names the earlier one."""
    agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), SPEC)
    state = agent.q.state_dict()  # the model file's policy is {"q": this}
    names = list(state)
    with torch.no_grad():
        third = state[names[2]]
        third[(0,) * third.ndim] = bad
        third[(1,) + (0,) * (third.ndim - 1)] = bad
        state[names[-1]][(0,) * state[names[-1]].ndim] = bad
    path = tmp_path / "diverged.pt"
    save_model(path, agent, RunConfig(env="toy"), SPEC, episode=1)
    with pytest.raises(ValueError) as e:
        load_model(path)
    assert str(e.value) == (f"model file {path} holds non-finite weights: q.{names[2]} has 2 NaN or inf of "
                            f"{state[names[2]].numel()} values (a diverged run?); it is not used")


def test_evaluate_refuses_a_nan_model_in_one_line(tmp_path):
    from typer.testing import CliRunner

    from ldvrl_bench.cli import app

    agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), SPEC)
    with torch.no_grad():
        for q in agent.q.parameters():
            q.fill_(float("nan"))
    first = "q." + next(iter(agent.q.state_dict()))
    path = tmp_path / "nan.pt"
    save_model(path, agent, RunConfig(env="toy", env_kwargs=TINY_ENV), SPEC, episode=1, env_config=TINY_ENV)
    res = CliRunner().invoke(app, ["evaluate", "--run", str(path), "--episodes", "1", "--no-progress"])
    assert res.exit_code == 2
    lines = [x for x in res.output.splitlines() if x.strip()]
    assert lines[-1].startswith(f"error: model file {path} holds non-finite weights: {first} has ")
    assert "Traceback" not in res.output and not any(x.startswith("error") for x in lines[:-1])


def test_a_file_that_is_no_pickle_is_called_damaged_not_unsafe(tmp_path):
    from ldvrl_bench.runs.model_files import load_torch_file

    p = tmp_path / "garbage.pt"
    p.write_text("garbage text, not a pickle")
    with pytest.raises(ValueError) as e:
        load_torch_file(p)
    assert str(e.value) == f"model file is not a torch file, or is corrupt or truncated: {p}"


def _snapshot(path, fill: float, *, episode: int, seed: int = 0):
    """A tiny DQN snapshot of run ``seed`` whose every weight and bias is ``fill``."""
    agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), SPEC)
    with torch.no_grad():
        for p in agent.q.parameters():
            p.fill_(fill)
    save_model(path, agent, RunConfig(env="toy", seed=seed), SPEC, episode=episode)
    return path


def test_average_models_writes_the_mean_weights_of_one_runs_snapshots(tmp_path):
    from ldvrl_bench.models.derive import average_models
    from ldvrl_runtime.detectors.model_files import sha256_file

    srcs = [_snapshot(tmp_path / f"model-{e}.pt", fill, episode=e) for e, fill in ((300, 1.0), (350, 2.0), (400, 6.0))]
    dst = tmp_path / "avg.pt"
    info = average_models(srcs, dst)
    back, rec = load_model(dst)
    # (1 + 2 + 6) / 3 = 3, in every parameter; the record is the latest snapshot's, its sources named
    for name, t in back.q.state_dict().items():
        assert torch.equal(t, torch.full_like(t, 3.0)), name
    assert rec["episode"] == 400
    assert [m["episode"] for m in info["derived_from"]["models"]] == [300, 350, 400]
    assert rec["derived_from"]["models"][1] == {"model": "model-350.pt", "sha256": sha256_file(srcs[1]), "episode": 350}
    # refusals, each by name: one source, a source twice, the output a source, an existing output,
    # another run's snapshot, a DDPG
    with pytest.raises(ValueError, match=r"give two or more snapshots of one run to average \(got 1\)"):
        average_models(srcs[:1], tmp_path / "one.pt")
    with pytest.raises(ValueError, match="a snapshot is named twice"):
        average_models([srcs[0], srcs[0]], tmp_path / "twice.pt")
    with pytest.raises(ValueError, match="is one of the source models"):
        average_models(srcs, srcs[2], force=True)
    with pytest.raises(ValueError, match="avg.pt exists"):
        average_models(srcs, dst)
    other = _snapshot(tmp_path / "other-run.pt", 9.0, episode=300, seed=1)
    with pytest.raises(ValueError, match="other-run.pt has another run_config than .*model-300.pt: average "
                                         "snapshots of one run only"):
        average_models([srcs[0], other], tmp_path / "mixed.pt")
    from ldvrl_bench.agents.ddpg import DDPGAgent, DDPGConfig

    ddpg = tmp_path / "ddpg.pt"
    ddpg_agent = DDPGAgent(DDPGConfig(network=NetworkConfig(fc_dims=(8,))), SPEC)
    save_model(ddpg, ddpg_agent, RunConfig(algo="ddpg", env="toy"), SPEC, episode=1)
    with pytest.raises(ValueError, match="holds a 'ddpg' agent; only DQN snapshots are averaged"):
        average_models([ddpg, srcs[0]], tmp_path / "d.pt")


def test_mirror_symmetrise_writes_the_same_weights_with_the_flag_on(tmp_path):
    from ldvrl_bench.models.derive import mirror_symmetrise_model
    from ldvrl_runtime.detectors.model_files import sha256_file

    agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), SPEC)
    src, dst = tmp_path / "m.pt", tmp_path / "m-mirror.pt"
    save_model(src, agent, RunConfig(env="toy"), SPEC, episode=7)
    info = mirror_symmetrise_model(src, dst)
    back, rec = load_model(dst)
    assert back.q.mirror_symmetric and rec["agent_config"]["mirror_symmetric"] is True
    assert rec["episode"] == 7 and rec["derived_from"]["sha256"] == sha256_file(src) == info["derived_from"]["sha256"]
    for a, b in zip(agent.q.state_dict().values(), back.q.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    # refusals, each by name: an existing output, the source itself, an already symmetric model, a DDPG
    with pytest.raises(ValueError, match="m-mirror.pt exists"):
        mirror_symmetrise_model(src, dst)
    with pytest.raises(ValueError, match="is the source model itself"):
        mirror_symmetrise_model(src, src, force=True)
    with pytest.raises(ValueError, match="already mirror-symmetric"):
        mirror_symmetrise_model(dst, tmp_path / "again.pt")
    from ldvrl_bench.agents.ddpg import DDPGAgent, DDPGConfig

    ddpg = tmp_path / "ddpg.pt"
    ddpg_agent = DDPGAgent(DDPGConfig(network=NetworkConfig(fc_dims=(8,))), SPEC)
    save_model(ddpg, ddpg_agent, RunConfig(algo="ddpg", env="toy"), SPEC, episode=1)
    with pytest.raises(ValueError, match="holds a 'ddpg' agent"):
        mirror_symmetrise_model(ddpg, tmp_path / "d2.pt")


def test_ensemble_models_serves_the_mean_q_of_its_members(tmp_path):
    from ldvrl_bench.agents.networks import QEnsemble
    from ldvrl_bench.models.derive import ensemble_models
    from ldvrl_runtime.detectors.model_files import sha256_file

    a = constant_q_model(tmp_path / "s0.pt", [0.0, 0, 0, 0, 0, 0, 0, 3], seed=0, spec=SPEC)
    b = constant_q_model(tmp_path / "s1.pt", [6.0, 0, 0, 0, 0, 0, 0, 0], seed=1, spec=SPEC)
    c = constant_q_model(tmp_path / "s2.pt", [0.0, 0, 0, 0, 0, 0, 3, 6], seed=2, spec=SPEC)
    info = ensemble_models([a, b, c], tmp_path / "ens.pt")
    agent, rec = load_model(tmp_path / "ens.pt")
    assert isinstance(agent.q, QEnsemble) and rec["agent_config"]["ensemble_members"] == 3
    frames, bbox = torch.rand(2, 2, 32, 32), torch.rand(2, 4)
    with torch.no_grad():
        q = agent.q(frames, bbox)
    # (0 + 6 + 0) / 3 = 2 for action 0, 3 / 3 = 1 for action 6, (3 + 0 + 6) / 3 = 3 for Hover (7)
    assert torch.equal(q, torch.tensor([[2.0, 0, 0, 0, 0, 0, 1, 3]] * 2))
    assert agent.as_policy().act(frames[0].numpy(), bbox[0].numpy()) == 7
    assert [(m["seed"], m["episode"]) for m in info["derived_from"]["models"]] == [(0, 100), (1, 101), (2, 102)]
    assert rec["derived_from"]["models"][1]["sha256"] == sha256_file(b)
    with pytest.raises(ValueError, match=r"give two or more DQN models to ensemble \(got 1\)"):
        ensemble_models([a], tmp_path / "one.pt")
    with pytest.raises(ValueError, match="a model is named twice"):
        ensemble_models([a, a], tmp_path / "twice.pt")
    with pytest.raises(ValueError, match="is one of the source models"):
        ensemble_models([a, b], b, force=True)
    with pytest.raises(ValueError, match="ens.pt exists"):
        ensemble_models([a, b], tmp_path / "ens.pt")
    with pytest.raises(ValueError, match="ens.pt is already an ensemble: give its single-network members"):
        ensemble_models([tmp_path / "ens.pt", a], tmp_path / "nested.pt")
    wide = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(16,))), SPEC)
    save_model(tmp_path / "wide.pt", wide, RunConfig(env="toy"), SPEC, episode=1)
    with pytest.raises(ValueError, match=r"wide.pt is of another setting than .*s0.pt \(its agent, env, wrappers or "
                                         r"frames differ\): ensemble seeds of one setting only"):
        ensemble_models([a, tmp_path / "wide.pt"], tmp_path / "mixed.pt")
    # the same network trained in another env (here: 20 obstacles, not the default) is another setting too
    other_env = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), SPEC)
    save_model(tmp_path / "env.pt", other_env, RunConfig(env="toy", seed=5), SPEC, episode=1,
               env_config={"n_obstacles": 20})
    with pytest.raises(ValueError, match="env.pt is of another setting than"):
        ensemble_models([a, tmp_path / "env.pt"], tmp_path / "mixed.pt")


def test_an_ensemble_config_is_refused_by_training_before_any_file_is_written(tmp_path):
    cfg = DQNConfig(network=NetworkConfig(fc_dims=(8,)), ensemble_members=3)
    with pytest.raises(ValueError, match=r"^ensemble_members=3 is not trained: train one network per seed, then "
                                         r"build the ensemble with `ldvrl-bench weights ensemble`$"):
        train(RunConfig(env="toy", episodes=1), cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()
    with pytest.raises(ValueError, match=r"DQNConfig.ensemble_members must be an integer >= 1, got 0"):
        DQNConfig(ensemble_members=0)


def test_a_vote_ensemble_acts_as_most_members_rank_first_and_breaks_ties_by_the_mean(tmp_path):
    from ldvrl_bench.models.derive import ensemble_models

    hover = [0.0] * 7 + [1.0]
    a = constant_q_model(tmp_path / "a.pt", [9.0] + [0.0] * 7, seed=0, spec=SPEC)  # ranks MoveRight (0) first
    b = constant_q_model(tmp_path / "b.pt", hover, seed=1, spec=SPEC)  # Hover (7)
    c = constant_q_model(tmp_path / "c.pt", hover, seed=2, spec=SPEC)  # Hover (7)
    frames, bbox = torch.rand(1, 2, 32, 32), torch.rand(1, 4)
    ensemble_models([a, b, c], tmp_path / "mean.pt")
    ensemble_models([a, b, c], tmp_path / "vote.pt", rule="vote")
    with torch.no_grad():
        mean_q = load_model(tmp_path / "mean.pt")[0].q(frames, bbox)
        vote = load_model(tmp_path / "vote.pt")[0].q(frames, bbox)
    # the mean of 9 and two 0s (3) beats the mean of 0 and two 1s (2/3): the mean pursues MoveRight
    assert int(mean_q.argmax()) == 0
    # two votes for Hover, one for MoveRight, plus the mean rescaled to [0, 0.5]: 3 -> 0.5, 2/3 -> 1/9, 0 -> 0
    assert torch.allclose(vote, torch.tensor([[1.5, 0, 0, 0, 0, 0, 0, 2 + 1 / 9]]))
    assert load_model(tmp_path / "vote.pt")[1]["agent_config"]["ensemble_rule"] == "vote"
    # a tie (one vote each): the higher mean Q wins, MoveRight's 4.5 over Hover's 0.5 (2 members)
    ensemble_models([a, b], tmp_path / "tie.pt", rule="vote")
    with torch.no_grad():
        tie = load_model(tmp_path / "tie.pt")[0].q(frames, bbox)
    assert torch.allclose(tie, torch.tensor([[1.5, 0, 0, 0, 0, 0, 0, 1 + 0.5 / 9]]))
    with pytest.raises(ValueError, match=r"unknown ensemble rule 'median': choose one of \('mean', 'vote', "
                                         r"'cautious'\)"):
        ensemble_models([a, b], tmp_path / "median.pt", rule="median")
    with pytest.raises(ValueError, match=r"DQNConfig.ensemble_rule must be one of \('mean', 'vote', 'cautious'\), "
                                         r"got 'max'"):
        DQNConfig(ensemble_rule="max")


def test_a_cautious_ensemble_hovers_where_any_member_ranks_hover_first_and_votes_elsewhere(tmp_path):
    from ldvrl_bench.models.derive import ensemble_models

    right = [9.0] + [0.0] * 7  # ranks MoveRight (0) first
    a = constant_q_model(tmp_path / "a.pt", right, seed=0, spec=SPEC)
    b = constant_q_model(tmp_path / "b.pt", right, seed=1, spec=SPEC)
    c = constant_q_model(tmp_path / "c.pt", [0.0] * 7 + [1.0], seed=2, spec=SPEC)  # Hover (7)
    d = constant_q_model(tmp_path / "d.pt", [0.0, 0.0, 2.0] + [0.0] * 5, seed=3, spec=SPEC)  # TurnRight (2)
    frames, bbox = torch.rand(2, 2, 32, 32), torch.rand(2, 4)
    ensemble_models([a, b, c], tmp_path / "vote.pt", rule="vote")
    ensemble_models([a, b, c], tmp_path / "cautious.pt", rule="cautious")
    with torch.no_grad():
        vote = load_model(tmp_path / "vote.pt")[0].q(frames, bbox)
        cautious = load_model(tmp_path / "cautious.pt")[0].q(frames, bbox)
    # means: MoveRight 6, Hover 1/3, the rest 0 -> rescaled 0.5, 1/36, 0; votes: MoveRight 2, Hover 1
    assert torch.allclose(vote, torch.tensor([[2.5, 0, 0, 0, 0, 0, 0, 1 + 1 / 36]] * 2))
    # the one Hover vote lifts Hover by the member count (3): 4 + 1/36 beats MoveRight's 2.5, on every row
    assert torch.allclose(cautious, torch.tensor([[2.5, 0, 0, 0, 0, 0, 0, 4 + 1 / 36]] * 2))
    assert load_model(tmp_path / "cautious.pt")[1]["derived_from"]["change"].endswith(
        "Hover where any member ranks it first")
    # no member ranks Hover first: the cautious rule is the vote (MoveRight 2 votes, TurnRight 1)
    ensemble_models([a, b, d], tmp_path / "no-hover.pt", rule="cautious")
    with torch.no_grad():
        no_hover = load_model(tmp_path / "no-hover.pt")[0].q(frames[:1], bbox[:1])
    assert torch.allclose(no_hover, torch.tensor([[2.5, 0, 1 + 0.5 * (2 / 3) / 6, 0, 0, 0, 0, 0]]))


def test_a_mirrored_ensemble_counts_each_members_mirror_image_as_a_second_voter(tmp_path):
    """Constant-Q members, whatever the frames: each member's twin ranks the mirror of its action first
    (MoveRight <-> MoveLeft, TurnRight <-> TurnLeft; Hover is its own mirror), so 2 members give 4 voters."""
    from ldvrl_bench.models.derive import ensemble_models

    a = constant_q_model(tmp_path / "a.pt", [9.0] + [0.0] * 7, seed=0, spec=SPEC)  # MoveRight (0)
    b = constant_q_model(tmp_path / "b.pt", [0.0, 0.0, 2.0] + [0.0] * 5, seed=1, spec=SPEC)  # TurnRight (2)
    c = constant_q_model(tmp_path / "c.pt", [0.0] * 7 + [1.0], seed=2, spec=SPEC)  # Hover (7)
    frames, bbox = torch.rand(2, 2, 32, 32), torch.rand(2, 4)
    ensemble_models([a, b], tmp_path / "vote.pt", rule="vote", mirror=True)
    ensemble_models([a, b, c], tmp_path / "cautious.pt", rule="cautious", mirror=True)
    ensemble_models([a, b], tmp_path / "mean.pt", rule="mean", mirror=True)
    with torch.no_grad():
        vote = load_model(tmp_path / "vote.pt")[0].q(frames, bbox)
        cautious = load_model(tmp_path / "cautious.pt")[0].q(frames, bbox)
        mean = load_model(tmp_path / "mean.pt")[0].q(frames, bbox)
    # voters a, a', b, b' rank 0, 1, 2, 3 first: one vote each; means over 4 voters 9/4, 9/4, 2/4, 2/4 -> rescaled
    # to [0, 0.5] by the span 9/4: 0.5, 0.5, 1/9, 1/9
    assert torch.allclose(vote, torch.tensor([[1.5, 1.5, 1 + 1 / 9, 1 + 1 / 9, 0, 0, 0, 0]] * 2))
    assert torch.allclose(mean, torch.tensor([[2.25, 2.25, 0.5, 0.5, 0, 0, 0, 0]] * 2))
    # 6 voters; c and its twin rank Hover first (2 votes) and lift it by the voter count, 6 (not the member
    # count, 3, which a vote of 2 + 0.5 could tie): means 9/6, 9/6, 2/6, 2/6, 0, 0, 0, 2/6 over the span 9/6
    assert torch.allclose(cautious, torch.tensor([[1.5, 1.5, 1 + 1 / 9, 1 + 1 / 9, 0, 0, 0, 2 + 1 / 9 + 6]] * 2))
    rec = load_model(tmp_path / "cautious.pt")[1]
    assert rec["agent_config"]["ensemble_mirror"] is True
    assert rec["derived_from"]["change"].endswith("each member voting on the observation and on its left-right "
                                                 "mirror image")
    assert load_model(a)[1]["agent_config"].get("ensemble_mirror", False) is False
    with pytest.raises(ValueError, match=r"DQNConfig.ensemble_mirror must be true or false, got 'yes'"):
        DQNConfig(ensemble_mirror="yes")


def test_a_mirrored_ensemble_is_mirror_symmetric_and_its_mean_is_the_members_mirror_average(tmp_path):
    """Two seeded random networks (the frames matter): the mirrored ensemble's Q on a mirrored state is its Q
    on the state with left and right swapped, which the plain ensemble's is not; and its mean is the mean of
    the two mirror-symmetric Q-networks (``QNetwork(mirror_symmetric=True)``, a separate implementation). A
    mirror table needs the paper's 8 actions."""
    from ldvrl_bench.agents.networks import QEnsemble, QNetwork, mirror_boxes
    from ldvrl_bench.models.derive import ensemble_models, mirror_symmetrise_model
    from ldvrl_runtime.actions import MIRRORED_ACTION

    paths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), SPEC)
        paths.append(tmp_path / f"s{seed}.pt")
        save_model(paths[-1], agent, RunConfig(env="toy", seed=seed), SPEC, episode=10)
    ensemble_models(paths, tmp_path / "plain.pt", rule="vote")
    ensemble_models(paths, tmp_path / "vote.pt", rule="vote", mirror=True)
    ensemble_models(paths, tmp_path / "mean.pt", rule="mean", mirror=True)
    sym = [mirror_symmetrise_model(p, tmp_path / f"sym{k}.pt") and tmp_path / f"sym{k}.pt" for k, p in enumerate(paths)]
    torch.manual_seed(7)
    frames, bbox = torch.rand(4, 2, 32, 32), torch.rand(4, 4) * 0.5
    flipped, boxes = torch.flip(frames, dims=(3,)), mirror_boxes(bbox)
    swap = list(MIRRORED_ACTION)
    with torch.no_grad():
        for name, symmetric in (("vote.pt", True), ("mean.pt", True), ("plain.pt", False)):
            q = load_model(tmp_path / name)[0].q
            gap = (q(flipped, boxes)[:, swap] - q(frames, bbox)).abs().max().item()
            assert (gap < 1e-5) == symmetric, (name, gap)
        mean = load_model(tmp_path / "mean.pt")[0].q(frames, bbox)
        by_members = sum(load_model(p)[0].q(frames, bbox) for p in sym) / 2
    torch.testing.assert_close(mean, by_members, atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match=r"a mirrored ensemble needs the 8 actions of paper Table 1 \(their mirror "
                                         r"table\), got n_actions=4"):
        QEnsemble([QNetwork(SPEC, NetworkConfig(fc_dims=(8,)), n_actions=4) for _ in range(2)], "vote", mirror=True)
