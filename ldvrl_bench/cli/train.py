"""`ldvrl-bench train`: train a DQN or DDPG agent (paper Algorithms 1 and 2)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from ldvrl_runtime.configs import check_threads
from ldvrl_runtime.fileio import output_lock, remove_stale_temps

if TYPE_CHECKING:
    from ldvrl_bench.agents.registry import AgentConfig


def _check_out(out: Path, force: bool) -> None:
    """Refuse an --out that is a file, or an existing folder holding something other than a run (unless forced)."""
    from ldvrl_bench.runs.rundir import is_run_directory

    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a run directory: choose a directory such as runs/NAME")
    if out.is_dir() and not is_run_directory(out) and any(out.iterdir()) and not force:
        raise ValueError(f"--out {out} is an existing folder that is not a training run: choose a new one "
                         f"(e.g. runs/NAME) or pass --force to write the run into it")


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
    precision: str | None = typer.Option(None, help="Update precision: fp32 or bf16 [default: the preset's where "
                                                    "the CPU has hardware bf16, else fp32]. With --resume: switch "
                                                    "the rest of the run."),
    checkpoint_every: int | None = typer.Option(None, min=1, help="Checkpoint every N episodes (default 25)."),
    snapshot_every: int | None = typer.Option(None, min=0, help="Also keep the policy as snapshots/model-EPISODE.pt "
                                                                "every N episodes (a multiple of "
                                                                "--checkpoint-every; default 0 = none), to choose "
                                                                "the model on validation seeds."),
    threads: int | None = typer.Option(None, min=1, help="torch intra-op threads (default 1, robust on a shared "
                                                         "machine; 2 is ~1.8x faster per update on an idle "
                                                         "2-core one)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last checkpoint with "
                                                        "its saved configs (only --episodes and --precision may "
                                                        "change)."),
    force: bool = typer.Option(False, "--force", help="Write into an existing --out folder that is not a run."),
    tensorboard: bool | None = typer.Option(None, "--tensorboard/--no-tensorboard",
                                            help="Write TensorBoard logs (default on)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show progress bars (warm-up, episodes)."),
) -> None:
    """Train an agent; writes config.json, episodes.csv, tb/, checkpoints/, model.pt and summary.json."""
    from ldvrl_bench.runs.config import new_run_configs
    from ldvrl_bench.runs.rundir import done_episodes, resumed_run_configs
    from ldvrl_bench.training.loop import train as run_training

    cfg: AgentConfig
    if threads is not None:
        check_threads(threads)
    if resume:
        given = {"--algo": algo, "--encoder": encoder, "--input": input_kind, "--preset": preset, "--seed": seed,
                 "--env": env, "--env-set": env_set or None, "--env-preset": env_preset,
                 "--set": agent_set or None,
                 "--checkpoint-every": checkpoint_every, "--snapshot-every": snapshot_every, "--threads": threads,
                 "--tensorboard": tensorboard,
                 "--force": force or None}
        conflicts = [k for k, v in given.items() if v is not None]
        if conflicts:
            raise ValueError(f"--resume continues {out} with its saved configs: {', '.join(conflicts)} would be "
                             f"ignored; drop {'it' if len(conflicts) == 1 else 'them'} (only --episodes and "
                             f"--precision may change)")
        rc, cfg = resumed_run_configs(out, episodes)
        done = done_episodes(out)
        if done >= rc.episodes:
            typer.echo(f"{out} is finished: {done} of {rc.episodes} episodes done; pass --episodes N with N > {done} "
                       f"to train it further")
            return
        if precision is not None and precision != cfg.precision:
            before, cfg = cfg.precision, replace(cfg, precision=precision)  # the config checks the value first
            typer.echo(f"precision: {before} until episode {done}, {precision} from here on (the "
                       f"checkpoint's weights and Adam state are fp32: only the update's autocast changes)", err=True)
    else:
        _check_out(out, force)
        rc, cfg = new_run_configs(algo=algo, encoder=encoder, input_kind=input_kind, preset=preset,
                                  episodes=episodes, seed=seed, env=env, env_set=env_set, env_preset=env_preset,
                                  agent_set=agent_set, precision=precision, checkpoint_every=checkpoint_every,
                                  snapshot_every=snapshot_every, threads=threads, tensorboard=tensorboard,
                                  on_note=lambda line: typer.echo(line, err=True))
    from ldvrl_bench.agents.common import slow_precision_warning

    slow = slow_precision_warning(cfg.precision)
    if slow is not None:
        typer.echo(slow, err=True)
    with output_lock(out):  # held for the run: a second train into the same run is refused, naming this PID
        if resume:  # a writer killed mid-checkpoint leaves hidden temp folders: they are never read, only removed
            for folder in (out, out / "checkpoints", out / "snapshots"):
                remove_stale_temps(folder)
        res = run_training(rc, cfg, out, resume=resume, progress=progress)
    s = res.summary
    typer.echo(f"done: {res.episodes_done} episodes, {res.global_step} env steps -> {out}")
    typer.echo(f"  last-50 success rate {s['success_rate_last_50']:.2f}, mean length {s['mean_length_last_50']:.1f}; "
               f"env {s['env_ms_per_step']:.1f} ms/step, update {s['update_ms_per_train_step']:.1f} ms/step, "
               f"checkpoints {s['time_s'].get('checkpoint_s', 0.0):.1f} s, "
               f"peak RSS {s['peak_rss_bytes'] / 2**20:.0f} MiB")
