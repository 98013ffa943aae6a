"""`ldvrl-bench train`: train a DQN or DDPG agent (paper Algorithms 1 and 2)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import typer

if TYPE_CHECKING:
    from ldvrl_bench.agents.model_io import AgentConfig

ConfigT = TypeVar("ConfigT", bound="AgentConfig")


def parse_assignments(items: list[str], what: str) -> dict[str, Any]:
    """``["a=1", "b=true", "c=[1,2]", "d=null"]`` -> {"a": 1, "b": True, "c": [1, 2], "d": None} (JSON values,
    else strings). ``None`` / ``none`` also mean null: ``--env-set world_seed=None`` is what a Python user types."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"{what} expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        if v.strip() in ("None", "none"):
            out[k.strip()] = None
            continue
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


def apply_agent_overrides(cfg: ConfigT, overrides: dict[str, Any]) -> ConfigT:
    """``cfg`` with ``--set`` overrides (``field`` or ``network.field``), each type-checked against its field."""
    from ldvrl_bench.agents.networks import NetworkConfig
    from ldvrl_runtime.configs import check_value

    net: dict[str, Any] = {}
    top: dict[str, Any] = {}
    for k, v in overrides.items():
        if k.startswith("network."):
            key = k.split(".", 1)[1]
            net[key] = check_value(NetworkConfig, key, v)
        elif k == "network":
            raise ValueError("--set network=... is not supported: set its fields, e.g. --set network.fc_dims=[64]")
        else:
            top[k] = check_value(type(cfg), k, v)
    return replace(cfg, network=replace(cfg.network, **net), **top)


def _check_out(out: Path, force: bool) -> None:
    """Refuse an --out that is a file, or an existing folder holding something other than a run (unless forced)."""
    from ldvrl_bench.agents.training import is_run_directory

    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a run directory: choose a directory such as runs/NAME")
    if out.is_dir() and not is_run_directory(out) and any(out.iterdir()) and not force:
        raise ValueError(f"--out {out} is an existing folder that is not a training run: choose a new one "
                         f"(e.g. runs/NAME) or pass --force to write the run into it")


def _done_episodes(out: Path) -> int:
    from ldvrl_runtime.provenance import read_json_key

    latest = out / "checkpoints" / "LATEST"
    return int(read_json_key(latest, "episode", "checkpoint pointer")) if latest.is_file() else 0


def train(
    out: Path = typer.Option(..., "--out", help="Run directory, e.g. runs/NAME."),
    algo: str | None = typer.Option(None, help="dqn (Algorithm 1, default) or ddpg (Algorithm 2)."),
    encoder: str | None = typer.Option(None, help="Temporal encoder: stack (frames as channels, paper; default) "
                                                  "or lstm."),
    input_kind: str | None = typer.Option(None, "--input", help="Network input: depth (default) or rgb frames."),
    preset: str | None = typer.Option(None, help="Hyperparameter preset: paper (default) or tuned (docs/agents.md)."),
    episodes: int | None = typer.Option(None, min=1, help="Training episodes ('epochs'); default 400. With "
                                                          "--resume: the new total (not below what is done)."),
    seed: int | None = typer.Option(None, min=0, help="Seed of networks, exploration, sampling and env episodes "
                                                      "(default 0)."),
    env: str | None = typer.Option(None, help="uav (ldvrl/UAVTracking-v0, default) or toy (ldvrl/ToyTracking-v0), "
                                              "or a Gymnasium id."),
    env_set: list[str] = typer.Option([], "--env-set", help="Env config field, KEY=VALUE (repeatable)."),
    env_preset: str | None = typer.Option(None, "--env-preset", help="Training env preset: domain-random (new "
                                          "worlds, both paths, 1.0-2.5 m/s, sensor noise; docs/generalisation.md) "
                                          "or domain-random-obstacles (the same with 20-80 obstacles)."),
    agent_set: list[str] = typer.Option([], "--set", help="Agent config field, KEY=VALUE or network.KEY=VALUE "
                                                          "(repeatable), e.g. --set learning_rate=1e-4."),
    precision: str | None = typer.Option(None, help="Override the preset's update precision: fp32 or bf16."),
    checkpoint_every: int | None = typer.Option(None, min=1, help="Checkpoint every N episodes (default 25)."),
    snapshot_every: int | None = typer.Option(None, min=0, help="Also keep the policy as snapshots/model-EPISODE.pt "
                                                                "every N episodes (a multiple of "
                                                                "--checkpoint-every; default 0 = none), to choose "
                                                                "the model on validation seeds."),
    threads: int | None = typer.Option(None, min=1, help="torch intra-op threads (default 1, robust on a shared "
                                                         "machine; 2 is ~1.8x faster per update on an idle "
                                                         "2-core one)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last checkpoint with "
                                                        "its saved configs (only --episodes may change)."),
    force: bool = typer.Option(False, "--force", help="Write into an existing --out folder that is not a run."),
    tensorboard: bool | None = typer.Option(None, "--tensorboard/--no-tensorboard",
                                            help="Write TensorBoard logs (default on)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show progress bars (warm-up, episodes)."),
) -> None:
    """Train an agent; writes config.json, episodes.csv, tb/, checkpoints/, model.pt and summary.json."""
    from ldvrl_bench.agents.ddpg import DDPGConfig
    from ldvrl_bench.agents.dqn import DQNConfig
    from ldvrl_bench.agents.training import RunConfig, read_run_record, saved_configs
    from ldvrl_bench.agents.training import train as run_training

    cfg: AgentConfig
    if resume:
        given = {"--algo": algo, "--encoder": encoder, "--input": input_kind, "--preset": preset, "--seed": seed,
                 "--env": env, "--env-set": env_set or None, "--env-preset": env_preset,
                 "--set": agent_set or None, "--precision": precision,
                 "--checkpoint-every": checkpoint_every, "--snapshot-every": snapshot_every, "--threads": threads,
                 "--tensorboard": tensorboard,
                 "--force": force or None}
        conflicts = [k for k, v in given.items() if v is not None]
        if conflicts:
            raise ValueError(f"--resume continues {out} with its saved configs: {', '.join(conflicts)} would be "
                             f"ignored; drop {'it' if len(conflicts) == 1 else 'them'} (only --episodes may change)")
        rc, cfg = saved_configs(read_run_record(out))
        if episodes is not None:
            done = _done_episodes(out)
            if episodes < done:
                raise ValueError(f"--episodes {episodes} is below the {done} episodes {out} has already done")
            rc = replace(rc, episodes=episodes)
    else:
        _check_out(out, force)
        algo = algo or "dqn"
        if algo not in ("dqn", "ddpg"):
            raise ValueError(f"--algo must be dqn or ddpg, got {algo!r}")
        base: type[DQNConfig] | type[DDPGConfig] = DQNConfig if algo == "dqn" else DDPGConfig
        cfg = base.preset_named(preset or "paper")
        overrides = parse_assignments(agent_set, "--set")
        overrides["network.encoder"] = encoder or "stack"
        if precision is not None:
            overrides["precision"] = precision
        cfg = apply_agent_overrides(cfg, overrides)
        from ldvrl_bench.agents.evaluation import apply_env_overrides

        env_kwargs: dict[str, Any] = {}
        wrappers: tuple[tuple[str, dict[str, Any]], ...] = ()
        if env_preset is not None:
            from ldvrl_bench.agents.suite import training_preset

            chosen = training_preset(env_preset)
            env_kwargs, wrappers = dict(chosen["env_kwargs"]), chosen["wrappers"]
        # the one --env-set rule (evaluate's too): type-checked by field, reward.FIELD / speeds.FIELD nested
        env_kwargs = apply_env_overrides(env or "uav", env_kwargs, parse_assignments(env_set, "--env-set"))
        rc = RunConfig(algo=algo, episodes=episodes or 400, seed=seed or 0, env=env or "uav",
                       env_kwargs=env_kwargs, wrappers=wrappers, input_kind=input_kind or "depth",
                       checkpoint_every=checkpoint_every or 25, snapshot_every=snapshot_every or 0,
                       torch_threads=threads or 1,
                       tensorboard=True if tensorboard is None else tensorboard)
    from ldvrl_bench.agents.common import slow_precision_warning

    slow = slow_precision_warning(cfg.precision)
    if slow is not None:
        typer.echo(slow, err=True)
    res = run_training(rc, cfg, out, resume=resume, progress=progress)
    s = res.summary
    typer.echo(f"done: {res.episodes_done} episodes, {res.global_step} env steps -> {out}")
    typer.echo(f"  last-50 success rate {s['success_rate_last_50']:.2f}, mean length {s['mean_length_last_50']:.1f}; "
               f"env {s['env_ms_per_step']:.1f} ms/step, update {s['update_ms_per_train_step']:.1f} ms/step, "
               f"checkpoints {s['time_s'].get('checkpoint_s', 0.0):.1f} s, "
               f"peak RSS {s['peak_rss_bytes'] / 2**20:.0f} MiB")
