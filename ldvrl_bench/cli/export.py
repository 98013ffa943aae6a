"""`ldvrl-bench export`: a trained DQN to the ONNX model that `ldvrl-run` serves."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from ldvrl_bench.cli.options import threads_option, use_threads


def export(
    run: Path = typer.Option(..., "--run", help="Training run directory (its model.pt) or a .pt model file."),
    out: Path = typer.Option(..., "--out", help="The .onnx file to write (e.g. weights/dqn.onnx)."),
    force: bool = typer.Option(False, "--force", help="Replace --out if it exists."),
    states: int = typer.Option(300, min=1, help="Check states: steps of real episodes (the model and the servo "
                                                "flying its env) on which ONNX Runtime must match torch."),
    seed: int = typer.Option(0, min=0, help="Selects the check episodes."),
    states_from: Path | None = typer.Option(None, "--states-from",
                                            help="Check on a recording's decisions instead (ldvrl-bench dataset "
                                                 "episodes), e.g. datasets/dqn-episodes.npz."),
    tolerance: float = typer.Option(1e-4, help="Largest |Q_onnx - Q_torch| accepted (fp32)."),
    precision: str = typer.Option("fp32", help="fp32 (exact), or int8-blockwise-fc: the big fully connected layer "
                                               "as blockwise int8 weights (0.44x the latency here; checked by "
                                               "action agreement, see docs/deployment.md)."),
    min_agreement: float = typer.Option(0.99, help="Action agreement with torch a reduced precision needs."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON."),
    threads: int = threads_option(),
) -> None:
    """Export the Q-network to ONNX (the runtime's contract: named inputs, dynamic batch, metadata), check it
    against torch on recorded states, and write it with a sidecar manifest (sha256, parity figures)."""
    threads = use_threads(threads)
    from ldvrl_bench.models.export import export_model

    res = export_model(run, out, force=force, n_states=states, seed=seed, tolerance=tolerance, states_from=states_from,
                       precision=precision, min_agreement=min_agreement)
    if as_json:
        typer.echo(json.dumps(res, indent=2))
        return
    par = res["parity"]
    typer.echo(f"wrote {res['onnx']} ({res['precision']}, {res['bytes'] / 1e6:.1f} MB, sha256 {res['sha256'][:12]}...) "
               f"from {res['source']} (sha256 {res['source_sha256'][:12]}...)")
    need = (f"tolerance {par['tolerance']:g}" if res["precision"] == "fp32"
            else f"needs >= {100 * par['min_agreement']:.2f}% agreement")
    typer.echo(f"parity on {par['n_states']} recorded states ({par['states']}): max |dQ| = {par['max_abs_dq']:.2e} "
               f"(|Q| up to {par['q_abs_max']:.2f}), argmax agreement {100 * par['argmax_agreement']:.2f}% "
               f"({par['near_ties']} near-ties); {need}")
    typer.echo(f"sidecar {res['sidecar']}" + (f"; manifest {res['manifest']} updated" if "manifest" in res else ""))


def ship_agent(
    run: Path | None = typer.Option(None, "--run", help="A finished training run folder (its model.pt and "
                                                         "config.json); leave it out to ship a derived --model."),
    name: str = typer.Option("dqn-depth-stack", "--name", help="File stem in weights/ (default: the shipped DQN's)."),
    model: Path | None = typer.Option(None, "--model", help="Ship this model file of the run instead of its final "
                                                            "model.pt, e.g. a snapshot chosen on validation seeds "
                                                            "(RUN/snapshots/model-EPISODE.pt); without --run, a "
                                                            "model `weights ensemble` or `weights average` wrote."),
    suite: Path | None = typer.Option(None, "--suite", help="A suite result (evaluate --suite ... --out DIR: DIR "
                                                            "or DIR/suite.json) that flew this run; its cells go "
                                                            "into the sidecar."),
    policy: str | None = typer.Option(None, "--policy", help="The model's label in --suite (default: --model, else "
                                                              "--run, as given)."),
    weights_dir: Path | None = typer.Option(None, "--weights-dir", help="Destination (default: the checkout's "
                                                                         "weights/)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing NAME.pt in the destination."),
) -> None:
    """Ship a trained agent: weights/NAME.pt + NAME.json (run config, training summary and, with --suite, the
    suite result it was measured with), sha256s in weights/manifest.json. --model ships one of the run's
    snapshots instead of its final model, or, without --run, a model derived from several runs (a `weights
    ensemble`), whose sources go into NAME.json. `ldvrl-bench export --run weights/NAME.pt` then carries
    that result into the ONNX sidecar."""
    from ldvrl_bench.evaluation.suite import policy_evaluation
    from ldvrl_bench.models.ship import ship_model
    from ldvrl_runtime import paths

    if run is None and model is None:
        raise ValueError("give --run RUN (a training run) or --model FILE (a model derived from several runs)")
    if run is not None and (not (run / "model.pt").is_file() or not (run / "config.json").is_file()):
        raise ValueError(f"--run {run} is not a finished training run (needs model.pt and config.json)")
    if model is not None and not model.is_file():
        raise ValueError(f"--model {model} does not exist")
    wd = weights_dir if weights_dir is not None else paths.weights_dir()
    if (wd / f"{name}.pt").exists() and not force:
        raise ValueError(f"{wd / f'{name}.pt'} exists; pass --force to replace it")
    evaluation = None
    if suite is not None:
        suite_json = suite / "suite.json" if suite.is_dir() else suite
        if not suite_json.is_file():
            raise ValueError(f"--suite {suite} holds no suite.json (ldvrl-bench evaluate --suite NAME --out DIR)")
        label = policy if policy is not None else str(model if model is not None else run)
        evaluation = policy_evaluation(suite_json, label)
    elif policy is not None:
        raise ValueError("--policy names the run in a --suite result; give --suite too")
    shipped = ship_model(run, wd, name, evaluation=evaluation, model_file=model)
    for fname, entry in shipped.items():
        typer.echo(f"{wd / fname}: sha256 {entry['sha256'][:12]}..., {entry['bytes']} bytes")
    if evaluation is not None:
        conds = evaluation["conditions"]
        worst = min(conds, key=lambda c: conds[c]["success_rate"])
        typer.echo(f"suite {evaluation['suite']} ({evaluation['split']} seeds, {evaluation['episodes']} episodes per "
                   f"condition) in {wd / (name + '.json')}: {len(conds)} conditions, lowest success "
                   f"{conds[worst]['success_rate']:.2f} ({worst})")
