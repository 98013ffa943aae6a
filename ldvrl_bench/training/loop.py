"""The training loop shared by DQN and DDPG: warm-up, episodes, logging, checkpoints and resume
(:func:`train`, behind ``ldvrl-bench train``). It writes the run directory of :mod:`ldvrl_bench.runs.rundir`.

Determinism: every environment episode k is reset with seed ``train_env_seed(seed, k)`` (even numbers;
evaluation uses odd ones, :func:`ldvrl_runtime.seeds.eval_env_seed`), the loop's actions and batch sampling
come from one ``numpy.random.Generator(seed)``, and torch/python/numpy global RNGs are seeded; a checkpoint
stores all their states, so ``resume=True`` continues a killed run exactly as if it had never stopped.

Algorithms are reached through the :class:`ldvrl_bench.agents.protocol.Agent` protocol only.
"""

from __future__ import annotations

import csv
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ldvrl_bench.agents.common import OffPolicyConfig, seed_everything, set_torch_threads
from ldvrl_bench.agents.protocol import Agent
from ldvrl_bench.agents.registry import AgentConfig, make_agent
from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_bench.runs.config import RunConfig
from ldvrl_bench.runs.model_files import save_model
from ldvrl_bench.runs.rundir import (
    SNAPSHOT_DIR,
    csv_fields,
    is_run_directory,
    read_rows,
    read_run_record,
    saved_configs,
    snapshot_name,
)
from ldvrl_bench.sim.envs import env_config_dict, frame_spec_for, make_env
from ldvrl_bench.sim.wrappers import wrap
from ldvrl_bench.training.checkpoint import checkpoint_name, latest_checkpoint, read_checkpoint, write_checkpoint
from ldvrl_runtime.configs import config_from_dict
from ldvrl_runtime.fileio import atomic_open, write_json_atomic
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.provenance import peak_rss_bytes, result_record
from ldvrl_runtime.seeds import train_env_seed  # THE seed rules (torch-free), re-exported


@dataclass
class TrainResult:
    """What :func:`train` returns."""

    out_dir: Path
    episodes_done: int
    global_step: int
    summary: dict[str, Any]


def stored_terminal(cfg: OffPolicyConfig, terminated: bool, truncated: bool, info: dict[str, Any]) -> bool:
    """The ``terminated`` flag the replay stores (no bootstrapping from s') for one env step."""
    if terminated and info.get("outcome") == "success" and not cfg.success_is_terminal:
        return False
    return bool(terminated or (truncated and cfg.timeout_is_terminal))


def _fmt(v: float | None) -> str:
    return "" if v is None or not np.isfinite(v) else f"{v:.6g}"


class _Session:
    """The state one call of :func:`train` works on: env, agent, replay, loop RNG and counters."""

    def __init__(self, rc: RunConfig, env: gym.Env[Any, Any], agent: Agent, replay: ReplayBuffer,
                 loop: dict[str, Any]) -> None:
        self.rc, self.env, self.agent, self.replay = rc, env, agent, replay
        self.cfg = agent.config
        self.rng = np.random.default_rng(rc.seed)
        self.loop = loop
        self.times: dict[str, float] = loop["time"]
        self.times.setdefault("checkpoint_s", 0.0)

    def reset(self) -> tuple[dict[str, np.ndarray], int]:
        s = train_env_seed(self.rc.seed, self.loop["env_episode"])
        self.loop["env_episode"] += 1
        obs, _ = self.env.reset(seed=s)
        self.replay.start_episode(obs)
        return obs, s

    def step(self, a_env: int, a_store: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """One env step, stored in the replay."""
        t0 = time.perf_counter()
        nxt, r, term, trunc, info = self.env.step(a_env)
        self.times["env_s"] += time.perf_counter() - t0
        self.replay.add(a_store, float(r), stored_terminal(self.cfg, term, trunc, info), nxt, bool(trunc))
        self.loop["global_step"] += 1
        return nxt, float(r), bool(term), bool(trunc), info


def _new_loop_state() -> dict[str, Any]:
    return {"episode": 0, "env_episode": 0, "global_step": 0, "train_step": 0, "warmup_done": False, "warmup": {},
            "time": {"env_s": 0.0, "update_s": 0.0, "act_s": 0.0, "wall_s": 0.0, "checkpoint_s": 0.0}}


def warm_up(s: _Session, progress: bool) -> None:
    """Algorithm 1/2 "data collection": ``learning_starts`` uniformly random steps into the replay."""
    total = s.cfg.learning_starts
    bar = None
    if progress and total > 0:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=f"warm-up ({total} random steps)", unit="step", dynamic_ncols=True)
    n_ep, steps, rets = 0, 0, []
    outcomes: dict[str, int] = {}
    try:
        while steps < total:
            s.reset()
            n_ep += 1
            ret = 0.0
            while steps < total:
                _, r, term, trunc, info = s.step(*s.agent.random_action(s.rng))
                steps += 1
                ret += r
                if bar is not None:
                    bar.update(1)
                if term or trunc:
                    outcome = str(info.get("outcome", "?"))
                    outcomes[outcome] = outcomes.get(outcome, 0) + 1
                    rets.append(ret)
                    break
    finally:
        if bar is not None:
            bar.close()
    s.loop.update(global_step=steps, warmup_done=True,
                  warmup={"steps": steps, "episodes": n_ep, "finished_episodes": len(rets),
                          "mean_return": float(np.mean(rets)) if rets else None, "outcomes": outcomes})


def training_episode(s: _Session, exploration_name: str) -> dict[str, Any]:
    """One training episode: exploring actions, replay writes, updates every ``train_frequency`` steps.

    Returns:
        Its episodes.csv row.
    """
    agent, cfg, times, loop = s.agent, s.cfg, s.times, s.loop
    ep = loop["episode"]
    obs, env_seed = s.reset()
    exploration = agent.exploration(ep, s.rc.episodes)
    ep_ret, ep_len, losses, qs, n_upd = 0.0, 0, [], [], 0
    before = {k: times[k] for k in ("env_s", "update_s", "act_s")}
    t_ep = time.perf_counter()
    while True:
        t0 = time.perf_counter()
        a_env, a_store = agent.act(obs, s.rng, exploration)
        times["act_s"] += time.perf_counter() - t0
        obs, r, term, trunc, info = s.step(a_env, a_store)
        loop["train_step"] += 1
        ep_ret += r
        ep_len += 1
        if loop["train_step"] % cfg.train_frequency == 0:
            t0 = time.perf_counter()
            for _ in range(cfg.gradient_steps):
                m = agent.update(s.replay.sample(cfg.batch_size, s.rng))
                losses.append(m["loss"])
                qs.append(m["q_mean"])
                n_upd += 1
            times["update_s"] += time.perf_counter() - t0
        agent.on_train_step(loop["train_step"])
        if term or trunc:
            break
    loop["episode"] = ep + 1
    return {
        "episode": ep + 1, "env_episode": loop["env_episode"] - 1, "env_seed": env_seed,
        "global_step": loop["global_step"], "length": ep_len, "return": _fmt(ep_ret),
        "outcome": str(info.get("outcome", "terminated" if term else "truncated")),
        "success": int(bool(info.get("is_success", False))), exploration_name: _fmt(exploration),
        "loss": _fmt(float(np.mean(losses)) if losses else None),
        "q_mean": _fmt(float(np.mean(qs)) if qs else None), "updates": n_upd,
        **{k: _fmt(times[k] - before[k]) for k in before}, "wall_s": _fmt(time.perf_counter() - t_ep),
    }


#: Progress-bar names of the exploration values.
_SHORT = {"epsilon": "eps", "noise_std": "noise"}


class EpisodeLog:
    """episodes.csv (appended per episode), TensorBoard scalars and the progress bar."""

    def __init__(self, out: Path, rc: RunConfig, fields: tuple[str, ...], rows: list[dict[str, Any]],
                 resume: bool, progress: bool) -> None:
        self.csv_path = out / "episodes.csv"
        self.fields = fields
        self.exploration_name = fields[fields.index("success") + 1]
        self.rows = rows
        self.writer: Any = None
        if rc.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(log_dir=str(out / "tb"), purge_step=len(rows) if resume else None)
        self.rc, self.progress = rc, progress
        self.bar: Any = None

    def start_progress(self) -> None:
        """Show the episode progress bar (after the warm-up's own bar)."""
        if self.progress and self.bar is None:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.rc.episodes, initial=len(self.rows), desc=f"train {self.rc.algo}", unit="ep",
                            dynamic_ncols=True)

    def rewrite(self) -> None:
        """Replace the CSV with the rows kept so far (a new run: the header only)."""
        with atomic_open(self.csv_path, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=self.fields)
            w.writeheader()
            w.writerows(self.rows)

    def add(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        with open(self.csv_path, "a", newline="", encoding="utf-8") as fh:
            csv.DictWriter(fh, fieldnames=self.fields).writerow(row)
        step = int(row["episode"])
        if self.writer is not None:
            self.writer.add_scalar("episode/length", row["length"], step)
            self.writer.add_scalar("episode/return", float(row["return"] or "nan"), step)
            self.writer.add_scalar("episode/success", row["success"], step)
            self.writer.add_scalar(f"episode/{self.exploration_name}", float(row[self.exploration_name]), step)
            if row["loss"]:
                self.writer.add_scalar("train/loss", float(row["loss"]), step)
                self.writer.add_scalar("train/q_mean", float(row["q_mean"]), step)
        if self.bar is not None:
            recent = self.rows[-20:]
            self.bar.set_postfix(ret=row["return"], len=row["length"],
                                 succ=f"{np.mean([int(x['success']) for x in recent]):.2f}",
                                 **{_SHORT.get(self.exploration_name, self.exploration_name):
                                    row[self.exploration_name]}, refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.writer is not None:
            self.writer.close()


def _check_same_run(saved: dict[str, Any], rc: RunConfig, cfg: AgentConfig, spec: FrameSpec, out: Path) -> None:
    """ValueError unless the run in ``out`` was started with these configs (the episode budget may grow)."""
    theirs_rc, theirs_cfg = saved_configs(saved)
    pairs = {"run": (asdict(theirs_rc) | {"episodes": None}, asdict(rc) | {"episodes": None}),
             # the precision may switch on resume: weights and Adam state are fp32 either way
             "agent": (replace(theirs_cfg, precision=cfg.precision), cfg),
             "frame_spec": (config_from_dict(FrameSpec, saved["frame_spec"]), spec)}
    for key, (theirs, mine) in pairs.items():
        if theirs != mine:
            raise ValueError(f"cannot resume {out}: its {key} config differs from this one ({out / 'config.json'})")


def _restore(s: _Session, out: Path) -> list[dict[str, Any]]:
    """Load the newest checkpoint into ``s``; returns the CSV rows it covers."""
    ck = latest_checkpoint(out / "checkpoints")
    loop = read_checkpoint(ck, s.agent, s.replay)
    s.rng.bit_generator.state = loop.pop("np_generator")
    s.loop.clear()
    s.loop.update(loop)
    s.times = s.loop["time"]
    s.times.setdefault("checkpoint_s", 0.0)
    rows: list[dict[str, Any]] = list(read_rows(out / "episodes.csv", s.agent.exploration_name))[: loop["episode"]]
    if len(rows) != loop["episode"]:
        raise ValueError(f"{out / 'episodes.csv'} has {len(rows)} episode rows, checkpoint {ck} expects "
                         f"{loop['episode']}")
    return rows


def _checkpoint(s: _Session, out: Path, spec: FrameSpec, env_config: dict[str, Any],
                wall: Callable[[], float]) -> None:
    t0 = time.perf_counter()
    s.times["wall_s"] = wall()
    state = dict(s.loop, np_generator=s.rng.bit_generator.state)
    write_checkpoint(out / "checkpoints", checkpoint_name(s.loop["episode"]), s.agent, s.replay, state)
    save_model(out / "model.pt", s.agent, s.rc, spec, s.loop["episode"], env_config)
    if s.rc.snapshot_every and s.loop["episode"] % s.rc.snapshot_every == 0:  # the bytes just written, copied
        (out / SNAPSHOT_DIR).mkdir(exist_ok=True)
        with open(out / "model.pt", "rb") as src, atomic_open(out / SNAPSHOT_DIR / snapshot_name(s.loop["episode"]),
                                                              "wb") as dst:
            shutil.copyfileobj(src, dst)
    s.times["checkpoint_s"] += time.perf_counter() - t0


def train(run_config: RunConfig, agent_config: AgentConfig, out_dir: str | os.PathLike[str], *,
          resume: bool = False, progress: bool = True, env_fn: Callable[[], gym.Env[Any, Any]] | None = None,
          stop_after_episodes: int | None = None) -> TrainResult:
    """Train one agent (Algorithm 1 or 2) and write the run directory.

    Args:
        run_config: episodes, seed, env, logging.
        agent_config: DQNConfig (algo "dqn") or DDPGConfig (algo "ddpg").
        out_dir: the run directory.
        resume: continue from ``out_dir/checkpoints/LATEST`` (the stored configs must match).
        progress: show progress bars (warm-up and episodes).
        env_fn: build the environment with this instead of ``make_env`` (tests).
        stop_after_episodes: stop after this many training episodes in total *without* a final
            checkpoint, as if the process had been killed (tests of resume).

    Returns:
        The run's TrainResult.

    Raises:
        ValueError: on an inconsistent configuration, an existing run without ``resume``, or an
            unusable checkpoint (naming the file).
    """
    rc, out = run_config, Path(out_dir)
    members = getattr(agent_config, "ensemble_members", 1)  # a DQN option
    if members > 1:  # before any file or env is made
        raise ValueError(f"ensemble_members={members} is not trained: train one network per seed, then build "
                         f"the ensemble with `ldvrl-bench weights ensemble`")
    set_torch_threads(rc.torch_threads)
    seed_everything(rc.seed)
    saved = read_run_record(out) if resume else None
    if saved is None and is_run_directory(out):
        raise ValueError(f"run directory {out} already holds a run: pass resume=True (--resume) or choose "
                         f"another --out")
    # a resumed run continues in the env it started in (its full recorded config, not today's defaults)
    env = env_fn() if env_fn is not None else make_env(rc.env, saved["env"] if saved else rc.env_kwargs,
                                                       rc.input_kind)
    if rc.wrappers:
        env = wrap(env, rc.wrappers)
    spec = frame_spec_for(env, rc.input_kind)
    agent = make_agent(rc.algo, agent_config, spec)
    # n-step returns are a DQN option (DQNConfig.n_step); every other config samples one-step transitions
    replay = ReplayBuffer(agent_config.buffer_size, spec, action_shape=agent.action_shape,
                          n_step=getattr(agent_config, "n_step", 1), gamma=agent_config.gamma)
    record: dict[str, Any] = {"run": rc.to_dict(), "agent": agent_config.to_dict(), "env": env_config_dict(env),
              "frame_spec": spec.to_dict()}
    fields = csv_fields(agent.exploration_name)
    s = _Session(rc, env, agent, replay, _new_loop_state())
    if saved is not None:
        _check_same_run(saved, rc, agent_config, spec, out)
        rows = _restore(s, out)
        if "precision_switches" in saved:
            record["precision_switches"] = saved["precision_switches"]
        before = saved["agent"].get("precision")
        if before != agent_config.precision:  # the run's config says which episodes ran in which precision
            record["precision_switches"] = [*saved.get("precision_switches", []), {
                "episode": s.loop["episode"], "from": before, "to": agent_config.precision}]
            write_json_atomic(out / "config.json", result_record(f"train-{rc.algo}", {"status": "resumed"},
                                                                 config=record, seed=rc.seed))
    else:
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(out / "config.json", result_record(f"train-{rc.algo}", {"status": "started"},
                                                             config=record, seed=rc.seed))
        rows = []
    wall_at_start, t_session = s.times["wall_s"], time.perf_counter()

    def wall() -> float:
        return float(wall_at_start + time.perf_counter() - t_session)

    log = EpisodeLog(out, rc, fields, rows, resume, progress)
    log.rewrite()
    stopped_early = False
    try:
        if not s.loop["warmup_done"]:
            warm_up(s, progress)
        log.start_progress()
        while s.loop["episode"] < rc.episodes:
            log.add(training_episode(s, agent.exploration_name))
            if stop_after_episodes is not None and s.loop["episode"] >= stop_after_episodes:
                stopped_early = s.loop["episode"] < rc.episodes
                break
            if s.loop["episode"] % rc.checkpoint_every == 0 or s.loop["episode"] == rc.episodes:
                _checkpoint(s, out, spec, record["env"], wall)
    finally:
        log.close()
        env.close()
    s.times["wall_s"] = wall()
    summary = summarize(log.rows, s.loop, replay, stopped_early)
    if not stopped_early:
        write_json_atomic(out / "summary.json", result_record(f"train-{rc.algo}-summary", summary,
                                                              config=record, seed=rc.seed))
    return TrainResult(out_dir=out, episodes_done=s.loop["episode"], global_step=s.loop["global_step"],
                       summary=summary)


def summarize(rows: list[dict[str, Any]], loop: dict[str, Any], replay: ReplayBuffer,
              stopped_early: bool) -> dict[str, Any]:
    """The run's summary.json results: totals, time split, checkpoint cost and memory."""
    t = loop["time"]
    lengths = [int(r["length"]) for r in rows]
    succ = [int(r["success"]) for r in rows]
    train_steps = loop["train_step"]
    return {
        "episodes": loop["episode"], "complete": not stopped_early, "global_step": loop["global_step"],
        "train_steps": train_steps, "warmup": loop["warmup"],
        "mean_length_last_50": float(np.mean(lengths[-50:])) if lengths else None,
        "success_rate_last_50": float(np.mean(succ[-50:])) if succ else None,
        "time_s": dict(t), "env_ms_per_step": 1000 * t["env_s"] / max(1, loop["global_step"]),
        "update_ms_per_train_step": 1000 * t["update_s"] / max(1, train_steps),
        "act_ms_per_train_step": 1000 * t["act_s"] / max(1, train_steps),
        "peak_rss_bytes": peak_rss_bytes(), "replay_bytes": replay.nbytes, "replay_transitions": len(replay),
    }
