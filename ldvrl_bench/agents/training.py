"""The training loop shared by DQN and DDPG: warm-up, episodes, logging, checkpoints and resume.

A run directory (``--out runs/NAME``) holds:

* ``config.json``: the result-record envelope (machine, versions, seed) around the run, agent and env
  configs and the frame spec.
* ``episodes.csv``: one row per training episode (length, return, outcome, epsilon/noise, loss, ...).
* ``tb/``: TensorBoard scalars (per episode).
* ``checkpoints/``: ``LATEST`` names the newest complete checkpoint directory ``ckpt-NNNNNN`` (agent +
  optimiser, replay, RNG states, loop counters); written to a temporary directory first, then renamed,
  then ``LATEST`` replaced atomically, so a kill at any moment leaves the previous checkpoint usable.
* ``model.pt``: the policy weights and the configs needed to rebuild it (updated at every checkpoint).
* ``summary.json``: totals, the env-vs-update time split and peak memory (at the end of the run).

Determinism: every environment episode k is reset with seed ``train_env_seed(seed, k)`` (even numbers;
evaluation uses odd ones, :func:`eval_env_seed`), the loop's actions and batch sampling come from one
``numpy.random.Generator(seed)``, and torch/python/numpy global RNGs are seeded; a checkpoint stores all
their states, so ``resume=True`` continues a killed run exactly as if it had never stopped.
"""

from __future__ import annotations

import csv
import json
import os
import resource
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ldvrl_bench.agents.common import rng_state, seed_everything, set_rng_state, set_torch_threads
from ldvrl_bench.agents.ddpg import DDPGAgent, DDPGConfig
from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig, linear_epsilon
from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_runtime.detectors.model_files import update_dir_manifest
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.provenance import read_json_key, result_record, write_json_atomic

ALGOS = ("dqn", "ddpg")
ENVS = ("uav", "toy")
INPUT_KINDS = ("depth", "rgb")
CSV_FIELDS = ("episode", "env_episode", "env_seed", "global_step", "length", "return", "outcome", "success",
              "epsilon", "loss", "q_mean", "updates", "env_s", "update_s", "act_s", "wall_s")
#: CSV columns that measure time (differ between otherwise identical runs).
TIME_FIELDS = ("env_s", "update_s", "act_s", "wall_s")

AgentConfig = DQNConfig | DDPGConfig
Agent = DQNAgent | DDPGAgent


@dataclass(frozen=True)
class RunConfig:
    """How a training run is executed (the algorithm's hyperparameters live in DQNConfig/DDPGConfig).

    Attributes:
        algo: "dqn" or "ddpg".
        episodes: training episodes ("epochs" in the paper; warm-up episodes are not counted).
        seed: seeds the networks' initialisation, the loop's RNG and the episodes' env seeds.
        env: "uav" (the PyBullet TrackingEnv) or "toy" (the tiny task of agents/toy_env.py).
        env_kwargs: EnvConfig fields (uav) or ToyTrackingEnv arguments (toy).
        input_kind: "depth" or "rgb" frames for the networks.
        checkpoint_every: write a checkpoint every this many training episodes (and at the end).
        torch_threads: torch intra-op threads (1: robust on a shared machine, see docs/agents.md).
        tensorboard: write TensorBoard scalars under ``tb/``.
    """

    algo: str = "dqn"
    episodes: int = 400
    seed: int = 0
    env: str = "uav"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    input_kind: str = "depth"
    checkpoint_every: int = 25
    torch_threads: int = 1
    tensorboard: bool = True

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"RunConfig.algo must be one of {ALGOS}, got {self.algo!r}")
        if self.env not in ENVS:
            raise ValueError(f"RunConfig.env must be one of {ENVS}, got {self.env!r}")
        if self.input_kind not in INPUT_KINDS:
            raise ValueError(f"RunConfig.input_kind must be one of {INPUT_KINDS}, got {self.input_kind!r}")
        for name, minimum in (("episodes", 1), ("seed", 0), ("checkpoint_every", 1), ("torch_threads", 1)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < minimum:
                raise ValueError(f"RunConfig.{name} must be an integer >= {minimum}, got {v!r}")
        if not isinstance(self.env_kwargs, dict):
            raise ValueError(f"RunConfig.env_kwargs must be a dict, got {type(self.env_kwargs).__name__}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunConfig:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


# ----------------------------------------------------------------------------------- env construction


def train_env_seed(seed: int, env_episode: int) -> int:
    """Env seed of the ``env_episode``-th reset of a training run (even; evaluation seeds are odd)."""
    return 2 * (seed * 1_000_003 + env_episode)


def eval_env_seed(seed: int, episode: int) -> int:
    """Env seed of evaluation episode ``episode`` under evaluation seed ``seed`` (odd: never trained on)."""
    return 2 * (seed * 1_000_003 + episode) + 1


def obs_mode_for(input_kind: str) -> str:
    return "depth" if input_kind == "depth" else "rgb"


def make_env(env: str, env_kwargs: dict[str, Any], input_kind: str) -> Any:
    """Build the training/evaluation environment named by ``env`` (imports the simulator lazily)."""
    if env == "toy":
        from ldvrl_bench.agents.toy_env import ToyTrackingEnv

        return ToyTrackingEnv(obs_mode=obs_mode_for(input_kind), **env_kwargs)
    if env == "uav":
        from ldvrl_bench.sim import EnvConfig, TrackingEnv

        return TrackingEnv(config=EnvConfig.from_dict(dict(env_kwargs)), obs_mode=obs_mode_for(input_kind))
    raise ValueError(f"env must be one of {ENVS}, got {env!r}")


def env_config_dict(env_obj: Any) -> dict[str, Any]:
    """The full configuration of an environment, for the run record."""
    cfg = getattr(env_obj, "config", None)
    if cfg is not None and hasattr(cfg, "to_dict"):
        return dict(cfg.to_dict())
    keys = ("width", "height", "n_frames", "max_depth_m", "max_steps", "success_steps", "drift", "reward_delay",
            "lost_reward")
    return {k: getattr(env_obj, k) for k in keys if hasattr(env_obj, k)}


def frame_spec_for(env_obj: Any, input_kind: str) -> FrameSpec:
    """The FrameSpec of an env's observations (shape from its observation space)."""
    space = env_obj.observation_space.spaces
    key = "depth_frames" if input_kind == "depth" else "rgb_frames"
    if key not in space:
        raise ValueError(f"environment observations have no {key!r} (input_kind={input_kind!r})")
    n, h, w = space[key].shape[:3]
    cfg = getattr(env_obj, "config", None)
    max_depth = float(getattr(cfg, "max_depth_m", getattr(env_obj, "max_depth_m", 20.0)))
    return FrameSpec(width=int(w), height=int(h), n_frames=int(n), max_depth_m=max_depth, input_kind=input_kind)


def make_agent(algo: str, config: AgentConfig, spec: FrameSpec) -> Agent:
    if algo == "dqn":
        if not isinstance(config, DQNConfig):
            raise ValueError(f"algo 'dqn' needs a DQNConfig, got {type(config).__name__}")
        return DQNAgent(config, spec)
    if not isinstance(config, DDPGConfig):
        raise ValueError(f"algo 'ddpg' needs a DDPGConfig, got {type(config).__name__}")
    return DDPGAgent(config, spec)


def agent_config_from_dict(algo: str, d: dict[str, Any]) -> AgentConfig:
    return DQNConfig.from_dict(d) if algo == "dqn" else DDPGConfig.from_dict(d)


# ------------------------------------------------------------------------------------------ checkpoints


def _torch_save_atomic(obj: Any, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _torch_load(path: Path) -> Any:
    if not path.is_file():
        raise ValueError(f"checkpoint file missing: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises RuntimeError / EOFError / UnpicklingError on damage
        raise ValueError(f"checkpoint file is corrupt or truncated: {path} ({type(e).__name__}: {e})") from e


def write_checkpoint(ckpt_root: Path, name: str, agent: Agent, replay: ReplayBuffer,
                     loop_state: dict[str, Any], keep: int = 1) -> Path:
    """Write checkpoint ``name`` atomically (temp dir + rename + LATEST) and prune older ones."""
    ckpt_root.mkdir(parents=True, exist_ok=True)
    final = ckpt_root / name
    tmp = ckpt_root / f".{name}.tmp{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    torch.save(agent.state_dict(), tmp / "agent.pt")
    torch.save({"loop": loop_state, "rng": rng_state()}, tmp / "state.pt")
    sizes = replay.save(tmp)
    sizes["agent.pt"] = (tmp / "agent.pt").stat().st_size
    sizes["state.pt"] = (tmp / "state.pt").stat().st_size
    (tmp / "manifest.json").write_text(json.dumps({"files": sizes}, indent=1), encoding="utf-8")
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    write_json_atomic(ckpt_root / "LATEST", {"checkpoint": name, "episode": loop_state["episode"]})
    old = sorted(p for p in ckpt_root.glob("ckpt-*") if p.is_dir() and p.name != name)
    for p in old[: max(0, len(old) - (keep - 1))]:
        shutil.rmtree(p, ignore_errors=True)
    return final


def latest_checkpoint(ckpt_root: Path) -> Path:
    """The directory named by ``checkpoints/LATEST``; ValueError naming the file if unusable."""
    latest = ckpt_root / "LATEST"
    if not latest.is_file():
        raise ValueError(f"no checkpoint to resume from: {latest} does not exist")
    try:
        name = json.loads(latest.read_text(encoding="utf-8"))["checkpoint"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"checkpoint pointer is corrupt or truncated: {latest} ({e})") from e
    d = ckpt_root / name
    manifest = d / "manifest.json"
    if not manifest.is_file():
        raise ValueError(f"checkpoint file missing: {manifest}")
    files = read_json_key(manifest, "files", "checkpoint file")
    for fname, size in files.items():
        p = d / fname
        if not p.is_file():
            raise ValueError(f"checkpoint file missing: {p}")
        if p.stat().st_size != size:
            raise ValueError(f"checkpoint file is truncated: {p} ({p.stat().st_size} bytes, expected {size})")
    return d


def save_model(path: Path, agent: Agent, run_config: RunConfig, spec: FrameSpec, episode: int,
               env_config: dict[str, Any] | None = None) -> None:
    """The deployable policy: weights + everything needed to rebuild the network and its env (atomic)."""
    _torch_save_atomic({"algo": run_config.algo, "agent_config": agent.config.to_dict(),
                        "run_config": run_config.to_dict(), "frame_spec": spec.to_dict(),
                        "env_config": env_config, "episode": episode, "policy": agent.policy_state_dict()}, path)


def load_model(path: str | os.PathLike[str]) -> tuple[Agent, dict[str, Any]]:
    """Rebuild the agent saved by :func:`save_model`; returns (agent, the saved record)."""
    rec = _torch_load(Path(path))
    try:
        algo = rec["algo"]
        cfg = agent_config_from_dict(algo, rec["agent_config"])
        spec = FrameSpec(**rec["frame_spec"])
        agent = make_agent(algo, cfg, spec)
        agent.load_policy_state_dict(rec["policy"])
    except (KeyError, TypeError) as e:
        raise ValueError(f"model file {path} is not an ldvrl-bench model ({e})") from e
    return agent, rec


# ------------------------------------------------------------------------------------------ the loop


@dataclass
class TrainResult:
    """What :func:`train` returns."""

    out_dir: Path
    episodes_done: int
    global_step: int
    summary: dict[str, Any]


def stored_terminal(cfg: AgentConfig, terminated: bool, truncated: bool, info: dict[str, Any]) -> bool:
    """The ``terminated`` flag the replay stores (no bootstrapping from s') for one env step."""
    if terminated and info.get("outcome") == "success" and not cfg.success_is_terminal:
        return False
    return bool(terminated or (truncated and cfg.timeout_is_terminal))


def _peak_rss_bytes() -> int:
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024  # Linux: KiB


def _read_csv(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _rewrite_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def _fmt(v: float | None) -> str:
    return "" if v is None or not np.isfinite(v) else f"{v:.6g}"


def train(run_config: RunConfig, agent_config: AgentConfig, out_dir: str | os.PathLike[str], *,
          resume: bool = False, progress: bool = True, env_fn: Callable[[], Any] | None = None,
          stop_after_episodes: int | None = None) -> TrainResult:
    """Train one agent (Algorithm 1 or 2) and write the run directory.

    Args:
        run_config: episodes, seed, env, logging.
        agent_config: DQNConfig (algo "dqn") or DDPGConfig (algo "ddpg").
        out_dir: the run directory.
        resume: continue from ``out_dir/checkpoints/LATEST`` (the stored configs must match).
        progress: show a progress bar.
        env_fn: build the environment with this instead of ``make_env`` (tests).
        stop_after_episodes: stop after this many training episodes in total *without* a final
            checkpoint, as if the process had been killed (tests of resume).

    Returns:
        The run's TrainResult.

    Raises:
        ValueError: on an inconsistent configuration, an existing run without ``resume``, or an
            unusable checkpoint (naming the file).
    """
    rc, cfg = run_config, agent_config
    out = Path(out_dir)
    ckpt_root = out / "checkpoints"
    cfg_path, csv_path = out / "config.json", out / "episodes.csv"
    set_torch_threads(rc.torch_threads)
    seed_everything(rc.seed)
    saved: dict[str, Any] | None = None
    if resume:
        if not cfg_path.is_file():
            raise ValueError(f"cannot resume: {cfg_path} does not exist")
        saved = read_json_key(cfg_path, "config", "run config")
    # a resumed run continues in the env it started in (its full recorded config, not today's defaults)
    env_kwargs = saved["env"] if saved is not None else rc.env_kwargs
    env = env_fn() if env_fn is not None else make_env(rc.env, env_kwargs, rc.input_kind)
    spec = frame_spec_for(env, rc.input_kind)
    agent = make_agent(rc.algo, cfg, spec)
    action_shape: tuple[int, ...] = () if rc.algo == "dqn" else (agent.n_actions,)
    replay = ReplayBuffer(cfg.buffer_size, spec, action_shape=action_shape)
    rng = np.random.default_rng(rc.seed)
    run_record_config = {"run": rc.to_dict(), "agent": cfg.to_dict(), "env": env_config_dict(env),
                         "frame_spec": spec.to_dict()}

    loop: dict[str, Any] = {"episode": 0, "env_episode": 0, "global_step": 0, "train_step": 0,
                            "warmup_done": False, "warmup": {}, "time": {"env_s": 0.0, "update_s": 0.0,
                                                                        "act_s": 0.0, "wall_s": 0.0}}
    rows: list[dict[str, Any]] = []
    if saved is not None:
        for key in ("run", "agent", "frame_spec"):
            mine = json.loads(json.dumps(run_record_config[key]))
            theirs = dict(saved[key])
            if key == "run":  # the episode budget may be extended on resume
                mine.pop("episodes", None)
                theirs.pop("episodes", None)
            if mine != theirs:
                raise ValueError(f"cannot resume {out}: its {key} config differs from this one ({cfg_path})")
        ck = latest_checkpoint(ckpt_root)
        agent.load_state_dict(_torch_load(ck / "agent.pt"))
        state = _torch_load(ck / "state.pt")
        replay.load(ck)
        loop = state["loop"]
        rng.bit_generator.state = loop.pop("np_generator")
        set_rng_state(state["rng"])
        rows = _read_csv(csv_path)[: loop["episode"]]
        if len(rows) != loop["episode"]:
            raise ValueError(f"{csv_path} has {len(rows)} episode rows, checkpoint {ck} expects {loop['episode']}")
        _rewrite_csv(csv_path, rows)
    else:
        if (ckpt_root / "LATEST").exists() or csv_path.exists():
            raise ValueError(f"run directory {out} already holds a run: pass resume=True (--resume) "
                             f"or choose another --out")
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(cfg_path, result_record(f"train-{rc.algo}", {"status": "started"},
                                                  config=run_record_config, seed=rc.seed))
        _rewrite_csv(csv_path, [])

    writer = None
    if rc.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(out / "tb"), purge_step=loop["episode"] if resume else None)

    times = loop["time"]
    t_session = time.perf_counter()
    wall_at_start = times["wall_s"]

    def env_reset() -> tuple[dict[str, np.ndarray], int]:
        s = train_env_seed(rc.seed, loop["env_episode"])
        loop["env_episode"] += 1
        o, _ = env.reset(seed=s)
        return o, s

    def timed_step(a: int) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        t0 = time.perf_counter()
        res = env.step(a)
        times["env_s"] += time.perf_counter() - t0
        return res

    # ---- warm-up: learning_starts uniformly random steps (Algorithm 1/2 "data collection") -------------
    if not loop["warmup_done"]:
        n_ep = 0
        rets: list[float] = []
        outcomes: dict[str, int] = {}
        steps = 0
        while steps < cfg.learning_starts:
            obs, _ = env_reset()
            replay.start_episode(obs)
            n_ep += 1
            ret = 0.0
            while steps < cfg.learning_starts:
                a_env, a_store = agent.random_action(rng)
                nxt, r, term, trunc, info = timed_step(a_env)
                steps += 1
                ret += r
                replay.add(a_store, r, stored_terminal(cfg, term, trunc, info), nxt, bool(trunc))
                obs = nxt
                if term or trunc:
                    outcomes[info.get("outcome", "?")] = outcomes.get(info.get("outcome", "?"), 0) + 1
                    rets.append(ret)
                    break
        loop["global_step"] = steps
        loop["warmup_done"] = True
        loop["warmup"] = {"steps": steps, "episodes": n_ep, "finished_episodes": len(rets),
                          "mean_return": float(np.mean(rets)) if rets else None, "outcomes": outcomes}

    # ---- training episodes -----------------------------------------------------------------------------
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=rc.episodes, initial=loop["episode"], desc=f"train {rc.algo}", unit="ep",
                   dynamic_ncols=True)
    stopped_early = False
    try:
        while loop["episode"] < rc.episodes:
            ep = loop["episode"]
            obs, env_seed = env_reset()
            replay.start_episode(obs)
            epsilon = linear_epsilon(cfg, ep, rc.episodes) if isinstance(cfg, DQNConfig) else cfg.exploration_noise
            ep_ret, ep_len, losses, qs, n_upd = 0.0, 0, [], [], 0
            ep_t = {"env_s": times["env_s"], "update_s": times["update_s"], "act_s": times["act_s"]}
            t_ep = time.perf_counter()
            while True:
                t0 = time.perf_counter()
                if isinstance(agent, DQNAgent):
                    a_env, a_store = agent.act(obs, rng, epsilon)
                else:
                    a_env, a_store = agent.act(obs, rng)
                times["act_s"] += time.perf_counter() - t0
                nxt, r, term, trunc, info = timed_step(a_env)
                replay.add(a_store, r, stored_terminal(cfg, term, trunc, info), nxt, bool(trunc))
                loop["global_step"] += 1
                loop["train_step"] += 1
                ep_ret += float(r)
                ep_len += 1
                if loop["train_step"] % cfg.train_frequency == 0:
                    t0 = time.perf_counter()
                    for _ in range(cfg.gradient_steps):
                        m = agent.update(replay.sample(cfg.batch_size, rng))
                        losses.append(m["loss"])
                        qs.append(m["q_mean"])
                        n_upd += 1
                    times["update_s"] += time.perf_counter() - t0
                agent.on_train_step(loop["train_step"])
                obs = nxt
                if term or trunc:
                    break
            outcome = str(info.get("outcome", "terminated" if term else "truncated"))
            row = {
                "episode": ep + 1, "env_episode": loop["env_episode"] - 1, "env_seed": env_seed,
                "global_step": loop["global_step"], "length": ep_len, "return": _fmt(ep_ret), "outcome": outcome,
                "success": int(bool(info.get("is_success", False))), "epsilon": _fmt(epsilon),
                "loss": _fmt(float(np.mean(losses)) if losses else None),
                "q_mean": _fmt(float(np.mean(qs)) if qs else None), "updates": n_upd,
                "env_s": _fmt(times["env_s"] - ep_t["env_s"]), "update_s": _fmt(times["update_s"] - ep_t["update_s"]),
                "act_s": _fmt(times["act_s"] - ep_t["act_s"]), "wall_s": _fmt(time.perf_counter() - t_ep),
            }
            rows.append(row)
            with open(csv_path, "a", newline="", encoding="utf-8") as fh:
                csv.DictWriter(fh, fieldnames=CSV_FIELDS).writerow(row)
            if writer is not None:
                writer.add_scalar("episode/length", ep_len, ep + 1)
                writer.add_scalar("episode/return", ep_ret, ep + 1)
                writer.add_scalar("episode/success", row["success"], ep + 1)
                writer.add_scalar("episode/epsilon_or_noise", epsilon, ep + 1)
                if losses:
                    writer.add_scalar("train/loss", float(np.mean(losses)), ep + 1)
                    writer.add_scalar("train/q_mean", float(np.mean(qs)), ep + 1)
            loop["episode"] = ep + 1
            if bar is not None:
                recent = rows[-20:]
                bar.set_postfix(ret=f"{ep_ret:.1f}", len=ep_len,
                                succ=f"{np.mean([int(x['success']) for x in recent]):.2f}",
                                eps=f"{epsilon:.2f}", refresh=False)
                bar.update(1)
            if stop_after_episodes is not None and loop["episode"] >= stop_after_episodes:
                stopped_early = loop["episode"] < rc.episodes
                break
            if loop["episode"] % rc.checkpoint_every == 0 or loop["episode"] == rc.episodes:
                times["wall_s"] = wall_at_start + time.perf_counter() - t_session
                state = dict(loop, np_generator=rng.bit_generator.state)
                write_checkpoint(ckpt_root, f"ckpt-{loop['episode']:06d}", agent, replay, state)
                save_model(out / "model.pt", agent, rc, spec, loop["episode"], run_record_config["env"])
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        close = getattr(env, "close", None)
        if close is not None:
            close()

    times["wall_s"] = wall_at_start + time.perf_counter() - t_session
    summary = _summarize(rows, loop, replay, stopped_early)
    if not stopped_early:
        write_json_atomic(out / "summary.json", result_record(f"train-{rc.algo}-summary", summary,
                                                              config=run_record_config, seed=rc.seed))
    return TrainResult(out_dir=out, episodes_done=loop["episode"], global_step=loop["global_step"],
                       summary=summary)


def _summarize(rows: list[dict[str, Any]], loop: dict[str, Any], replay: ReplayBuffer,
               stopped_early: bool) -> dict[str, Any]:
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
        "peak_rss_bytes": _peak_rss_bytes(), "replay_bytes": replay.nbytes, "replay_transitions": len(replay),
    }


def ship_model(run_dir: str | os.PathLike[str], weights_dir: str | os.PathLike[str], name: str) -> dict[str, Any]:
    """Copy a run's ``model.pt`` and its config to ``weights_dir/NAME.pt`` + ``NAME.json``; add both to
    ``weights_dir/manifest.json`` (merged: entries of other files are kept) with their sha256.

    Raises:
        ValueError: if the run has no model/config or ``name`` is not a plain file stem.
    """
    run, wd = Path(run_dir), Path(weights_dir)
    if not name or "/" in name or name.startswith("."):
        raise ValueError(f"name must be a plain file stem like 'dqn-depth-stack', got {name!r}")
    model, cfg = run / "model.pt", run / "config.json"
    for p in (model, cfg):
        if not p.is_file():
            raise ValueError(f"cannot ship {run}: {p} does not exist")
    load_model(model)  # refuse a damaged model
    wd.mkdir(parents=True, exist_ok=True)
    dst_model, dst_cfg = wd / f"{name}.pt", wd / f"{name}.json"
    tmp = dst_model.with_name(f".{dst_model.name}.tmp{os.getpid()}")
    shutil.copyfile(model, tmp)
    os.replace(tmp, dst_model)
    summary = run / "summary.json"
    record = {"source_run": str(run), "config": json.loads(cfg.read_text(encoding="utf-8")),
              "summary": json.loads(summary.read_text(encoding="utf-8")) if summary.is_file() else None}
    write_json_atomic(dst_cfg, record)
    manifest = json.loads(update_dir_manifest(wd, [dst_model.name, dst_cfg.name]).read_text(encoding="utf-8"))
    return {p.name: manifest["files"][p.name] for p in (dst_model, dst_cfg)}
