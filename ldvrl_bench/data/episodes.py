"""``ldvrl-bench dataset episodes``: record full observations and the actions a policy took.

The file format is the runtime's (:mod:`ldvrl_runtime.io.recording`: one ``.npz``, JSON header, no
pickle, written atomically), so ``ldvrl-run --source FILE`` replays it with nothing but the runtime.
Episodes are played by THE episode runner (:func:`ldvrl_bench.sim.episodes.run_episode`) on the
held-out evaluation env seeds of ``ldvrl-bench evaluate --seeds S``: episode i uses
``eval_env_seed(S, i)``, so a recording of the shipped DQN holds exactly the states ``evaluate`` sees.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ldvrl_bench.agents.baselines import ServoPolicy
from ldvrl_bench.runs.model_files import load_model
from ldvrl_bench.sim import EnvConfig, TrackingEnv
from ldvrl_bench.sim.episodes import run_episode
from ldvrl_runtime.detectors.model_files import sha256_file
from ldvrl_runtime.fileio import check_new_file
from ldvrl_runtime.frames import obs_to_codes
from ldvrl_runtime.io.recording import write_recording
from ldvrl_runtime.progress import JobProgress
from ldvrl_runtime.provenance import result_record
from ldvrl_runtime.seeds import eval_env_seed

#: Recorder names that are not model files.
BASELINE_RECORDERS = ("servo",)


def _recorder(model: str) -> tuple[Callable[[dict[str, np.ndarray]], int], Callable[[dict[str, np.ndarray]],
                                                                                   np.ndarray] | None,
                                   dict[str, Any], dict[str, Any]]:
    """(action of obs, Q-values of obs or None, env config dict, recorder description)."""
    if model == "servo":
        servo = ServoPolicy()
        return servo, None, {}, {"policy": "servo", "model": None, "sha256": None}
    path = Path(model)
    if path.suffix != ".pt" or not path.is_file():
        raise ValueError(f"--model must be 'servo' or an existing .pt model file (weights/dqn-depth-stack.pt), "
                         f"got {model!r}")

    agent, rec = load_model(path)
    if getattr(agent, "algo", rec.get("algo")) != "dqn":
        raise ValueError(f"{path} is a {rec.get('algo')!r} model; episode recordings take a DQN (its Q-values "
                         f"are recorded) or 'servo'")
    env_config = rec.get("env_config") or (rec.get("run_config") or {}).get("env_kwargs") or {}
    observed = agent.policy()  # THE preprocessing in front of the torch Q-network

    def q_of(obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.asarray(observed.q_values_of(obs), dtype=np.float32)

    def act(obs: dict[str, np.ndarray]) -> int:
        return int(np.argmax(q_of(obs)))

    return act, q_of, dict(env_config), {"policy": "dqn", "model": str(path), "sha256": sha256_file(path)}


def record_episodes(model: str, out: str | os.PathLike[str], *, episodes: int = 2, seed: int = 0, rgb: bool = False,
                    force: bool = False, progress: bool = False) -> dict[str, Any]:
    """Fly ``model`` for ``episodes`` evaluation episodes and write the recording to ``out``.

    Args:
        model: ``servo`` or a DQN ``.pt`` file (its env config is used, as ``evaluate`` does).
        out: the ``.npz`` to write (refused if it exists, unless ``force``).
        episodes: episodes to record.
        seed: evaluation seed: episode i uses env seed ``eval_env_seed(seed, i)``.
        rgb: also store the RGB frames (about 3x the file).
        force: overwrite an existing ``out``.
        progress: show a progress bar.

    Returns:
        A summary: path, bytes, decisions, episodes (env seed, outcome, length each).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    dest = check_new_file(out, force=force)
    act, q_of, env_config, recorder = _recorder(model)
    env = TrackingEnv(config=EnvConfig.from_dict(env_config), obs_mode="full")
    spec = env.frame_spec
    rows: dict[str, list[Any]] = {k: [] for k in ("depth_codes", "boxes", "target_mask", "actions", "episode",
                                                           "step", "q_values", "rgb")}
    episode_info: list[dict[str, Any]] = []
    bar = None
    if progress:
        bar = JobProgress("record", episodes, "episodes")
    try:
        for e in range(episodes):
            env_seed = eval_env_seed(seed, e)
            step = [0]
            if hasattr(act, "reset"):
                act.reset()

            def recording_policy(obs: dict[str, np.ndarray], e: int = e, step: list[int] = step) -> int:
                codes, box = obs_to_codes(obs, spec)
                q = q_of(obs) if q_of is not None else None
                a = int(np.argmax(q)) if q is not None else int(act(obs))
                rows["depth_codes"].append(codes)
                rows["boxes"].append(box)
                rows["target_mask"].append((obs["seg_frames"][-1] == env.target_id).astype(np.uint8))
                rows["actions"].append(np.int16(a))
                rows["episode"].append(np.int32(e))
                rows["step"].append(np.int32(step[0]))
                if q is not None:
                    rows["q_values"].append(q)
                if rgb:
                    rows["rgb"].append(np.asarray(obs["rgb_frames"], dtype=np.uint8))
                step[0] += 1
                return a

            res = run_episode(env, recording_policy, env_seed)
            episode_info.append({"env_seed": env_seed, "outcome": res["outcome"], "success": bool(res["success"]),
                                 "length": int(res["length"]), "return": float(res["return"])})
            if bar is not None:
                bar.update(1)
    finally:
        env.close()
        if bar is not None:
            bar.close()
    dtypes = {"depth_codes": np.uint8, "boxes": np.float32, "target_mask": np.uint8, "actions": np.int16,
              "episode": np.int32, "step": np.int32, "q_values": np.float32, "rgb": np.uint8}
    arrays = {k: np.asarray(np.stack(v), dtype=dtypes[k]) for k, v in rows.items() if v}
    config = {"model": model, "episodes": episodes, "seed": seed, "rgb": rgb, "env_config": env.config.to_dict()}
    prov = result_record("dataset-episodes", None, config=config, seed=seed)
    prov.pop("results")
    header = {"frame_spec": spec.to_dict(), "frame_interval_s": env.config.frame_interval_s,
              "action_duration_s": env.config.action_duration_s, "recorder": recorder, "episodes": episode_info,
              "env_seed_rule": "episode i: eval_env_seed(seed, i) = 2 * (seed * 1_000_003 + i) + 1",
              "provenance": prov}
    path = write_recording(dest, header, arrays)
    return {"path": str(path), "bytes": path.stat().st_size, "decisions": int(arrays["actions"].shape[0]),
            "episodes": episode_info, "recorder": recorder}
