"""`ldvrl-bench agent ...`: models derived from trained DQNs (mirror-symmetrise, average, ensemble, an
ensemble's member, a distilled single network) and shipping one (``ship``). Each writes a model file that
evaluate, export and ship take like any run's model."""

from __future__ import annotations

from pathlib import Path

import typer

from ldvrl_bench.cli.export import ship_agent
from ldvrl_bench.cli.options import named_files

agent_app = typer.Typer(no_args_is_help=True, help="Trained agents: derive a model from DQN model files "
                                                   "(mirror-symmetrise, average, ensemble, member, distill) and "
                                                   "ship one.")


def mirror_symmetrise(
    model: Path = typer.Argument(..., help="A DQN model file (.pt: a run's model.pt, a snapshot, weights/NAME.pt)."),
    out: Path | None = typer.Option(None, help="Destination .pt (default: MODEL's name with -mirror, beside it)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out."),
) -> None:
    """Write a mirror-symmetric copy of a trained DQN: Q(s, a) averaged with Q(mirrored s, mirrored a).

    Same weights, one config flag (agent_config.mirror_symmetric); the policy then flies a left-right
    mirrored world exactly as its mirror image. Evaluate, export and ship the new file like any model.
    """
    from ldvrl_bench.models.derive import mirror_symmetrise_model

    dst = out if out is not None else model.with_name(f"{model.stem}-mirror{model.suffix or '.pt'}")
    with named_files():
        rec = mirror_symmetrise_model(model, dst, force=force)
    typer.echo(f"wrote {rec['model']} (sha256 {rec['sha256'][:12]}): {model} with mirror_symmetric on")


def average(
    models: list[Path] = typer.Argument(..., help="Two or more snapshots of one DQN run "
                                        "(RUN/snapshots/model-EPISODE.pt, or its model.pt)."),
    out: Path = typer.Option(..., help="Destination .pt (a new file)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out."),
) -> None:
    """Write the uniform weight average of snapshots of one DQN run (stochastic weight averaging).

    One policy from the late snapshots of a run, instead of a choice among them on a few validation episodes
    (docs/agents.md). Evaluate, export and ship the new file like any model.
    """
    from ldvrl_bench.models.derive import average_models

    with named_files():
        rec = average_models(list(models), out, force=force)
    episodes = ", ".join(str(m["episode"]) for m in rec["derived_from"]["models"])
    typer.echo(f"wrote {rec['model']} (sha256 {rec['sha256'][:12]}): the mean of {len(models)} snapshots "
               f"(episodes {episodes})")


def ensemble(
    models: list[Path] = typer.Argument(..., help="Two or more DQN models of one setting (e.g. each seed's chosen "
                                        "snapshot)."),
    out: Path = typer.Option(..., help="Destination .pt (a new file)."),
    rule: str = typer.Option("mean", help="mean (the mean Q-value), vote (the action most members rank first, "
                                          "ties by the mean Q) or cautious (the vote, but Hover wherever any "
                                          "member ranks it first)."),
    mirror: bool = typer.Option(False, "--mirror", help="Each member also votes on the left-right mirrored "
                                "observation (twice the voters and the forward cost; a mirror-symmetric policy)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out."),
) -> None:
    """Write a Q-ensemble: one policy from several DQNs of one setting (e.g. three seeds' chosen snapshots).

    The models must be seeds of one setting (the same agent, env, wrappers and frames); the forward cost
    is their sum (docs/agents.md). Evaluate and export the new file like any model (ONNX:
    one graph, served by ldvrl-run).
    """
    from ldvrl_bench.models.derive import ensemble_models

    with named_files():
        rec = ensemble_models(list(models), out, rule=rule, mirror=mirror, force=force)
    seeds = ", ".join(str(m["seed"]) for m in rec["derived_from"]["models"])
    twins = " and their mirror images" if mirror else ""
    typer.echo(f"wrote {rec['model']} (sha256 {rec['sha256'][:12]}): the {rule} of {len(models)} models{twins} "
               f"(run seeds {seeds})")


def member(
    model: Path = typer.Argument(..., help="A Q-ensemble model file (e.g. weights/dqn-ensemble.pt)."),
    index: int = typer.Option(..., "--index", help="Which member: 0 to the member count - 1."),
    out: Path = typer.Option(..., help="Destination .pt (a new file)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out."),
) -> None:
    """Write one member of a Q-ensemble as a plain single-network DQN model file.

    The member's weights, unchanged, with ensemble_members 1: one forward pass per decision, the single
    network the ensemble is made of. Evaluate, export and ship the new file like any model.
    """
    from ldvrl_bench.models.derive import ensemble_member

    with named_files():
        rec = ensemble_member(model, index, out, force=force)
    source = rec["derived_from"].get("source") or {}
    of = f" ({source['model']}, episode {source.get('episode')})" if "model" in source else ""
    typer.echo(f"wrote {rec['model']} (sha256 {rec['sha256'][:12]}): member {index} of {model}{of}")


def distill(
    out: Path = typer.Option(..., help="The run folder (new, or one to --resume)."),
    teacher: str = typer.Option("weights/dqn-ensemble.pt", help="The model file whose greedy actions the "
                                "student learns (default: the Q-ensemble the shipped network was distilled "
                                "from)."),
    seed: int = typer.Option(0, help="Seeds the student (its starting member), the episodes and the sampling."),
    set_: list[str] = typer.Option([], "--set", help="A setting of the recipe, FIELD=VALUE (repeatable): rounds, "
                                   "episodes_per_round, teacher_mix, epochs, batch_size, learning_rate, init "
                                   "(member / fresh), mirror_augment, extra_conditions, extra_fraction, threads."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out after its last finished round."),
) -> None:
    """Distil a model (by default the Q-ensemble weights/dqn-ensemble.pt) into ONE network (DAgger).

    The teacher flies round 0 of its own training distribution; each later round the student flies more of each
    episode and the teacher labels every state; after each round the student learns the teacher's actions on
    everything gathered (mirror-augmented). Writes --out/model.pt (evaluate, export and ship it like any model),
    rounds.jsonl (per round: states, agreement with the teacher, rollouts' success, loss) and resumable rounds.
    """
    from ldvrl_bench.training.distill import distill as run_distill
    from ldvrl_bench.training.distill import distill_config

    cfg = distill_config(set_, teacher=teacher, seed=seed)
    with named_files():
        res = run_distill(cfg, out, resume=resume)
    last = res["rounds"][-1]
    typer.echo(f"wrote {res['model']} (sha256 {res['sha256'][:12]}): {len(res['rounds'])} rounds, {res['states']:,} "
               f"labelled states, {res['time_s']['wall_s']:.0f} s; last round: the student agrees with the teacher "
               f"on {last['agreement']:.3f} of the states, its rollouts succeed {last['success_rate']:.2f}")


agent_app.command("mirror-symmetrise")(mirror_symmetrise)
agent_app.command("average")(average)
agent_app.command("ensemble")(ensemble)
agent_app.command("member")(member)
agent_app.command("distill")(distill)
agent_app.command("ship")(ship_agent)
