"""`ldvrl-bench export`: a trained DQN to the ONNX model that `ldvrl-run` serves."""

from __future__ import annotations

import json
from pathlib import Path

import typer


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
    tolerance: float = typer.Option(1e-4, help="Largest |Q_onnx - Q_torch| accepted."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON."),
) -> None:
    """Export the Q-network to ONNX (the runtime's contract: named inputs, dynamic batch, metadata), check it
    against torch on recorded states, and write it with a sidecar manifest (sha256, parity figures)."""
    from ldvrl_bench.agents.export import export_model

    res = export_model(run, out, force=force, n_states=states, seed=seed, tolerance=tolerance, states_from=states_from)
    if as_json:
        typer.echo(json.dumps(res, indent=2))
        return
    par = res["parity"]
    typer.echo(f"wrote {res['onnx']} ({res['bytes'] / 1e6:.1f} MB, sha256 {res['sha256'][:12]}...) from "
               f"{res['source']} (sha256 {res['source_sha256'][:12]}...)")
    typer.echo(f"parity on {par['n_states']} recorded states ({par['states']}): max |dQ| = {par['max_abs_dq']:.2e} "
               f"(tolerance {par['tolerance']:g}, |Q| up to {par['q_abs_max']:.2f}), argmax agreement "
               f"{100 * par['argmax_agreement']:.2f}% ({par['near_ties']} near-ties)")
    typer.echo(f"sidecar {res['sidecar']}" + (f"; manifest {res['manifest']} updated" if "manifest" in res else ""))
