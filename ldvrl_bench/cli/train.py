"""`ldvrl-bench train`: train a DQN or DDPG agent (paper Algorithms 1 and 2)."""

from __future__ import annotations

import json
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import typer


def parse_assignments(items: list[str], what: str) -> dict[str, Any]:
    """``["a=1", "b=true", "c=[1,2]"]`` -> {"a": 1, "b": True, "c": [1, 2]} (JSON values, else strings)."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise typer.BadParameter(f"expected KEY=VALUE, got {item!r}", param_hint=what)
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


def _apply_agent_overrides(cfg: Any, overrides: dict[str, Any]) -> Any:
    from ldvrl_bench.agents.networks import NetworkConfig

    names = {f.name for f in fields(cfg)}
    net = cfg.network.to_dict()
    top: dict[str, Any] = {}
    for k, v in overrides.items():
        if k.startswith("network."):
            key = k.split(".", 1)[1]
            if key not in net:
                raise ValueError(f"unknown network field {key!r} (fields: {sorted(net)})")
            net[key] = v
        elif k in names and k != "network":
            top[k] = v
        else:
            raise ValueError(f"unknown {type(cfg).__name__} field {k!r} (fields: {sorted(names - {'network'})})")
    return replace(cfg, network=NetworkConfig.from_dict(net), **top)


def train(
    out: Path = typer.Option(..., "--out", help="Run directory, e.g. runs/NAME."),
    algo: str = typer.Option("dqn", help="dqn (Algorithm 1) or ddpg (Algorithm 2)."),
    encoder: str = typer.Option("stack", help="Temporal encoder: stack (frames as channels, paper) or lstm."),
    input_kind: str = typer.Option("depth", "--input", help="Network input: depth or rgb frames."),
    preset: str = typer.Option("paper", help="Hyperparameter preset: paper or tuned (see docs/agents.md)."),
    episodes: int | None = typer.Option(None, min=1, help="Training episodes ('epochs'); default 400."),
    seed: int = typer.Option(0, min=0, help="Seed of networks, exploration, sampling and env episodes."),
    env: str = typer.Option("uav", help="uav (the PyBullet TrackingEnv) or toy (tiny test task)."),
    env_set: list[str] = typer.Option([], "--env-set", help="Env config field, KEY=VALUE (repeatable)."),
    agent_set: list[str] = typer.Option([], "--set", help="Agent config field, KEY=VALUE or network.KEY=VALUE "
                                                          "(repeatable), e.g. --set learning_rate=1e-4."),
    precision: str | None = typer.Option(None, help="Override the preset's update precision: fp32 or bf16."),
    checkpoint_every: int = typer.Option(25, min=1, help="Checkpoint every N episodes."),
    threads: int = typer.Option(1, min=1, help="torch intra-op threads (1 is robust on a shared machine; "
                                                  "2 is ~1.8x faster per update on an idle 2-core one)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last checkpoint "
                                                        "(its saved configs are used; --episodes may extend it)."),
    tensorboard: bool = typer.Option(True, "--tensorboard/--no-tensorboard", help="Write TensorBoard logs."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Train an agent; writes config.json, episodes.csv, tb/, checkpoints/, model.pt and summary.json."""
    from ldvrl_bench.agents.ddpg import DDPGConfig
    from ldvrl_bench.agents.dqn import DQNConfig
    from ldvrl_bench.agents.training import RunConfig, agent_config_from_dict
    from ldvrl_bench.agents.training import train as run_training

    try:
        if resume:
            cfg_path = out / "config.json"
            if not cfg_path.is_file():
                raise ValueError(f"cannot resume: {cfg_path} does not exist")
            saved = json.loads(cfg_path.read_text(encoding="utf-8"))["config"]
            rc = RunConfig.from_dict(saved["run"])
            if episodes is not None:
                rc = replace(rc, episodes=episodes)
            cfg: Any = agent_config_from_dict(rc.algo, saved["agent"])
        else:
            if algo not in ("dqn", "ddpg"):
                raise typer.BadParameter(f"must be dqn or ddpg, got {algo!r}", param_hint="--algo")
            base = DQNConfig if algo == "dqn" else DDPGConfig
            cfg = base.preset_named(preset)
            overrides = parse_assignments(agent_set, "--set")
            overrides["network.encoder"] = encoder
            if precision is not None:
                overrides["precision"] = precision
            cfg = _apply_agent_overrides(cfg, overrides)
            rc = RunConfig(algo=algo, episodes=episodes or 400, seed=seed, env=env,
                           env_kwargs=parse_assignments(env_set, "--env-set"), input_kind=input_kind,
                           checkpoint_every=checkpoint_every, torch_threads=threads, tensorboard=tensorboard)
        res = run_training(rc, cfg, out, resume=resume, progress=progress)
    except (ValueError, TypeError) as e:
        raise typer.BadParameter(str(e)) from e
    s = res.summary
    typer.echo(f"done: {res.episodes_done} episodes, {res.global_step} env steps -> {out}")
    typer.echo(f"  last-50 success rate {s['success_rate_last_50']:.2f}, mean length {s['mean_length_last_50']:.1f}; "
               f"env {s['env_ms_per_step']:.1f} ms/step, update {s['update_ms_per_train_step']:.1f} ms/step, "
               f"peak RSS {s['peak_rss_bytes'] / 2**20:.0f} MiB")
