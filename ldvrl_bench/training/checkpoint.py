"""Training checkpoints: write, locate and read them (the format of ``RUN/checkpoints/``).

``checkpoints/LATEST`` names the newest complete checkpoint directory ``ckpt-NNNNNN``, which holds:

* ``agent.pt``: the agent's state dict (networks, targets, optimisers, counters);
* ``state.pt``: the loop's counters and the python / numpy / torch RNG states (plain data and tensors);
* ``replay_*.npy`` + ``replay_meta.json``: the *filled part* of the replay (see ``ReplayBuffer.save``);
* ``manifest.json``: the size of every file above, checked before anything is read, so a truncated
  file is named instead of half-loaded.

A checkpoint is filled in a temporary directory that replaces ``ckpt-NNNNNN`` whole
(:func:`ldvrl_runtime.fileio.atomic_directory`), and ``LATEST`` is replaced atomically afterwards: a
kill at any moment leaves the previous checkpoint usable. Torch files are read with
``weights_only=True`` (:func:`ldvrl_bench.runs.model_files.load_torch_file`).

Cost (docs/agents.md): the replay dominates; ~46 KB per stored depth transition.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from ldvrl_bench.agents.common import rng_state, set_rng_state
from ldvrl_bench.agents.protocol import Agent
from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_bench.runs.model_files import load_torch_file, save_torch_file
from ldvrl_runtime.fileio import atomic_directory, write_json_atomic
from ldvrl_runtime.provenance import read_json_key


def checkpoint_name(episode: int) -> str:
    return f"ckpt-{episode:06d}"


def write_checkpoint(ckpt_root: Path, name: str, agent: Agent, replay: ReplayBuffer,
                     loop_state: dict[str, Any], keep: int = 1) -> Path:
    """Write checkpoint ``name`` atomically, point ``LATEST`` at it and prune all but the newest ``keep``."""
    final = ckpt_root / name
    with atomic_directory(final) as tmp:
        save_torch_file(agent.state_dict(), tmp / "agent.pt")
        save_torch_file({"loop": loop_state, "rng": rng_state()}, tmp / "state.pt")
        sizes = replay.save(tmp)
        sizes["agent.pt"] = (tmp / "agent.pt").stat().st_size
        sizes["state.pt"] = (tmp / "state.pt").stat().st_size
        write_json_atomic(tmp / "manifest.json", {"files": sizes})
    write_json_atomic(ckpt_root / "LATEST", {"checkpoint": name, "episode": loop_state["episode"]})
    old = sorted(p for p in ckpt_root.glob("ckpt-*") if p.is_dir() and p.name != name)
    for p in old[: max(0, len(old) - (keep - 1))]:
        shutil.rmtree(p, ignore_errors=True)
    return final


def latest_checkpoint(ckpt_root: Path) -> Path:
    """The directory named by ``checkpoints/LATEST``, its files checked against its manifest.

    Raises:
        ValueError: naming the file when the pointer, the manifest or a file is missing, corrupt or truncated.
    """
    latest = ckpt_root / "LATEST"
    if not latest.is_file():
        raise ValueError(f"no checkpoint to resume from: {latest} does not exist (a run stopped before its first "
                         f"checkpoint has nothing to resume: start it again with a new --out)")
    name = read_json_key(latest, "checkpoint", "checkpoint pointer")
    if not isinstance(name, str) or not name.startswith("ckpt-") or "/" in name:
        raise ValueError(f"checkpoint pointer is corrupt or truncated: {latest} (checkpoint {name!r})")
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


def read_checkpoint(ckpt_dir: Path, agent: Agent, replay: ReplayBuffer) -> dict[str, Any]:
    """Restore ``agent``, ``replay`` (in place, into its preallocated arrays) and the global RNGs from
    ``ckpt_dir``; returns the loop state it was written with."""
    agent.load_state_dict(load_torch_file(ckpt_dir / "agent.pt", "checkpoint file"))
    state = load_torch_file(ckpt_dir / "state.pt", "checkpoint file")
    replay.load(ckpt_dir)
    set_rng_state(state["rng"])
    loop: dict[str, Any] = state["loop"]
    return loop
