"""The run-directory format (``--out runs/NAME``) and what reads it.

A run directory holds:

* ``config.json``: the result-record envelope (machine, versions, seed) around the run, agent and env
  configs and the frame spec (:func:`read_run_record`).
* ``episodes.csv``: one row per training episode (:func:`csv_fields`; :func:`read_rows`).
* ``tb/``: TensorBoard scalars (per episode).
* ``checkpoints/``: see :mod:`ldvrl_bench.training.checkpoint`.
* ``model.pt``: the policy (:mod:`ldvrl_bench.runs.model_files`; updated at every checkpoint).
* ``snapshots/model-EPISODE.pt``: policy snapshots (``RunConfig.snapshot_every``; :func:`snapshot_name`).
* ``summary.json``: totals, the env-vs-update time split, checkpoint time and peak memory (at the end).

:func:`run_setting` says which runs are seeds of one setting (what ``plot`` averages and the suite pools).
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

from ldvrl_bench.agents.registry import AgentConfig, agent_config_from_dict
from ldvrl_bench.runs.config import RunConfig
from ldvrl_runtime.provenance import read_json_key

#: CSV columns that measure time (differ between otherwise identical runs).
TIME_FIELDS = ("env_s", "update_s", "act_s", "wall_s")


#: Column names of the exploration value in runs written before it was named per algorithm.
LEGACY_EXPLORATION_FIELD = "epsilon"


def csv_fields(exploration_name: str) -> tuple[str, ...]:
    """The episodes.csv columns of an agent whose exploration value is called ``exploration_name``."""
    return ("episode", "env_episode", "env_seed", "global_step", "length", "return", "outcome", "success",
            exploration_name, "loss", "q_mean", "updates", *TIME_FIELDS)


#: The DQN run's columns (``epsilon``); a DDPG run has ``noise_std`` in its place.
CSV_FIELDS = csv_fields("epsilon")


def read_run_record(run_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``config`` of ``RUN/config.json`` ({"run", "agent", "env", "frame_spec"}): THE resume-config read.

    Raises:
        ValueError: naming the file if it does not exist, is corrupt, or lacks one of those parts.
    """
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise ValueError(f"cannot resume: {path} does not exist (not a training run directory)")
    saved = read_json_key(path, "config", "run config")
    missing = [k for k in ("run", "agent", "env", "frame_spec") if not isinstance(saved, dict) or k not in saved]
    if missing:
        raise ValueError(f"run config is corrupt or truncated: {path} (no {', '.join(missing)})")
    return dict(saved)


def saved_configs(saved: dict[str, Any]) -> tuple[RunConfig, AgentConfig]:
    """The RunConfig and agent config of a run record (as read by :func:`read_run_record`)."""
    rc = RunConfig.from_dict(saved["run"])
    return rc, agent_config_from_dict(rc.algo, saved["agent"])


def run_setting(config: dict[str, Any]) -> tuple[str, str]:
    """(key, label) of a run's setting, from its ``config.json`` ``config``: everything that makes it this
    experiment (algo, input, every agent setting, the env config and its wrappers) and nothing that only
    makes it this seed; runs with equal keys are seeds of one setting (``plot`` averages them, the suite
    pools them). The label names preset, encoder, input and a reward other than ours; two settings can
    share a label (e.g. the default env and a domain-randomised one), so tell them apart by key."""
    run, agent = config["run"], config["agent"]
    env = config.get("env") or {}
    key = json.dumps({"algo": run["algo"], "input": run["input_kind"], "agent": agent, "env": config.get("env"),
                      "wrappers": run.get("wrappers")}, sort_keys=True)
    reward = (env.get("reward") or {}).get("variant", "ldvrl")
    extra = "" if reward == "ldvrl" else f", reward {reward}"
    label = (f"{str(run['algo']).upper()} ({agent.get('preset', '?')}, {agent['network']['encoder']}, "
             f"{run['input_kind']}{extra})")
    return key, label


def distinct_labels(settings: list[tuple[str, str]]) -> list[str]:
    """The labels of (key, label) settings, a short hash of the key added where two keys share a label."""
    import hashlib

    return [f"{lab} #{hashlib.sha256(key.encode()).hexdigest()[:6]}"
            if len({k for k, lb in settings if lb == lab}) > 1 else lab for key, lab in settings]


def is_run_directory(path: Path) -> bool:
    """True if ``path`` holds (the start of) a training run."""
    return (path / "config.json").is_file() or (path / "episodes.csv").is_file() or \
        (path / "checkpoints" / "LATEST").is_file()


def read_rows(path: Path, exploration_name: str) -> list[dict[str, str]]:
    """The rows of an episodes.csv; an older run's ``epsilon`` column is renamed to ``exploration_name``."""
    if not path.is_file():
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        if exploration_name not in r and LEGACY_EXPLORATION_FIELD in r:
            r[exploration_name] = r.pop(LEGACY_EXPLORATION_FIELD)
    return rows


#: Where a run keeps its policy snapshots (``RunConfig.snapshot_every``).
SNAPSHOT_DIR = "snapshots"


def snapshot_name(episode: int) -> str:
    """File name of the policy snapshot after ``episode`` training episodes (sorts by episode)."""
    return f"model-{episode:06d}.pt"


def model_file_of(run: str | Path) -> Path:
    """The model file a ``--run`` names: a ``.pt`` file itself, or a run directory's ``model.pt``.

    Raises:
        ValueError: naming ``run`` when it is neither.
    """
    p = Path(run)
    if p.suffix == ".pt":
        if not p.is_file():
            raise ValueError(f"model file {p} does not exist")
        return p
    if p.is_dir():
        if not (p / "model.pt").is_file():
            raise ValueError(f"run {p} has no trained model: {p / 'model.pt'} does not exist")
        return p / "model.pt"
    if p.exists():
        raise ValueError(f"{p} is neither a run directory nor a .pt model file")
    raise ValueError(f"run {p} does not exist: give a run directory (holding a model.pt) or a .pt model file")


def done_episodes(run_dir: Path) -> int:
    """Training episodes the run's newest checkpoint holds (0 before the first one)."""
    latest = run_dir / "checkpoints" / "LATEST"
    return int(read_json_key(latest, "episode", "checkpoint pointer")) if latest.is_file() else 0


def resumed_run_configs(run_dir: Path, episodes: int | None = None) -> tuple[RunConfig, AgentConfig]:
    """The saved configs of the run in ``run_dir``, to continue it (``train --resume``); ``episodes`` raises the
    episode budget (None keeps it).

    Raises:
        ValueError: ``run_dir`` is no run (named), or ``episodes`` is below what it has done.
    """
    rc, cfg = saved_configs(read_run_record(run_dir))
    if episodes is not None:
        done = done_episodes(run_dir)
        if episodes < done:
            raise ValueError(f"--episodes {episodes} is below the {done} episodes {run_dir} has already done")
        rc = replace(rc, episodes=episodes)
    return rc, cfg
