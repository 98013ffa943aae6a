"""`ldvrl-bench models`: parameter counts and sizes per algorithm (paper Fig. 12)."""

from __future__ import annotations

import json

import typer
from rich.console import Console
from rich.table import Table


def models(
    input_kind: str = typer.Option("depth", "--input", help="Network input: depth or rgb."),
    encoder: str = typer.Option("stack", help="Temporal encoder: stack or lstm."),
    as_json: bool = typer.Option(False, "--json", help="Print the result record as JSON."),
) -> None:
    """Parameters and MB of DQN, DDPG, TD3 and SAC, counting every network (online and target)."""
    from ldvrl_bench.agents.networks import NetworkConfig, model_size_table
    from ldvrl_runtime.frames import FrameSpec
    from ldvrl_runtime.provenance import result_record

    spec = FrameSpec(input_kind=input_kind)
    net = NetworkConfig(encoder=encoder)
    rows = model_size_table(spec, net)
    if as_json:
        rec = result_record("models", rows, config={"frame_spec": spec.to_dict(), "network": net.to_dict()})
        typer.echo(json.dumps(rec, indent=2))
        return
    t = Table(title=f"Fig. 12: model size per algorithm ({encoder} encoder, {input_kind} "
                    f"{spec.n_frames}x{spec.height}x{spec.width})")
    for c in ("algorithm", "networks (online + target)", "online params", "total params", "total MB"):
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(r["algo"].upper(), ", ".join(r["networks"]), f"{r['online_parameters']:,}",
                  f"{r['total_parameters']:,}", f"{r['size_mb']:.2f}")
    Console().print(t)
