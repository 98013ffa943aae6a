"""`ldvrl-bench env ...`: roll out reference policies, draw the world map."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

env_app = typer.Typer(no_args_is_help=True, help="The tracking world: rollouts, GIFs and the map.")


@env_app.command("rollout")
def rollout(
    policy: str = typer.Option("servo", help="Reference policy: random or servo."),
    episodes: int = typer.Option(5, min=1, help="Episodes to run."),
    seed: int = typer.Option(0, help="Seed of the first episode (episode i uses seed + i)."),
    gif: Path | None = typer.Option(None, help="Write an animation of the first episode (depth | seg | chase) to "
                                    "this .gif file, e.g. runs/servo.gif."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --gif file."),
    as_json: bool = typer.Option(False, "--json", help="Print per-episode results and the summary as JSON."),
) -> None:
    """Run a reference policy; print per-episode length, return and outcome."""
    from ldvrl_bench.agents.baselines import make_policy
    from ldvrl_bench.sim import TrackingEnv
    from ldvrl_bench.sim.episodes import run_episode
    from ldvrl_bench.sim.video import episode_frame, write_gif
    from ldvrl_runtime.fileio import check_new_file

    if gif is not None:  # before the episodes: a refusal costs nothing
        if gif.suffix.lower() != ".gif":
            raise ValueError(f"--gif must name a .gif file, got {str(gif)!r}")
        check_new_file(gif, force=force, option="--gif")
    pol = make_policy(policy, seed=seed)  # an unknown name is a ValueError naming the valid ones
    env = TrackingEnv(obs_mode="full" if gif else "depth", render_mode="rgb_array" if gif else None)
    rows = []
    frames: list[np.ndarray] = []

    def draw(obs: dict[str, np.ndarray]) -> None:
        frames.append(episode_frame(obs, env.target_id, env.render()))

    for ep in range(episodes):
        pol.reset(seed=seed + ep)
        record = ep == 0 and gif is not None
        rec = run_episode(env, pol, seed + ep, on_reset=draw if record else None,
                          on_step=(lambda step: draw(step.obs)) if record else None)
        rows.append({"episode": ep, "seed": seed + ep, "length": rec["length"], "return": round(rec["return"], 4),
                     "outcome": rec["outcome"]})
    env.close()
    summary = {
        "policy": policy,
        "episodes": episodes,
        "success_rate": float(np.mean([r["outcome"] == "success" for r in rows])),
        "mean_length": float(np.mean([r["length"] for r in rows])),
        "mean_return": float(np.mean([r["return"] for r in rows])),
    }
    if gif:
        write_gif(gif, frames)
    if as_json:
        typer.echo(json.dumps({"episodes": rows, "summary": summary}, indent=2))
        return
    t = Table(title=f"{policy} policy, {episodes} episodes")
    for col in ("episode", "seed", "length", "return", "outcome"):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(*(str(r[k]) for k in ("episode", "seed", "length", "return", "outcome")))
    con = Console()
    con.print(t)
    con.print(f"success rate {summary['success_rate']:.0%}, mean length {summary['mean_length']:.1f}, "
              f"mean return {summary['mean_return']:.2f}" + (f"; GIF: {gif}" if gif else ""))


@env_app.command("map")
def map_cmd(
    out: Path = typer.Option(Path("out/map.png"), help="Image to write: .png, .pdf or .svg."),
    world_seed: int = typer.Option(0, min=0, help="Obstacle layout seed."),
    mirrored: bool = typer.Option(False, help="Draw the mirrored path."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file."),
) -> None:
    """Draw the top view: area, obstacles and the target's path with its four legs (paper Fig. 5)."""
    from ldvrl_bench.sim.video import MAP_FORMATS, draw_map
    from ldvrl_runtime.fileio import check_new_file

    if out.suffix.lower() not in MAP_FORMATS:
        raise ValueError(f"--out must end in one of {list(MAP_FORMATS)}, got {str(out)!r}")
    check_new_file(out, force=force)
    draw_map(out, world_seed=world_seed, mirrored=mirrored)
    typer.echo(f"wrote {out}")
