"""Models derived from trained DQN model files, without training: the mirror-symmetrised network, the
weight average of one run's snapshots, the Q-ensemble of seeds of one setting, and one member of such an
ensemble as a plain network (``ldvrl-bench agent mirror-symmetrise | average | ensemble | member``). Each
writes a model file whose ``derived_from`` names every source and its sha256.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ldvrl_bench.agents.networks import ENSEMBLE_RULES
from ldvrl_bench.runs.model_files import load_model, save_torch_file
from ldvrl_bench.runs.rundir import run_setting
from ldvrl_runtime.detectors.model_files import sha256_file
from ldvrl_runtime.fileio import check_new_file
from ldvrl_runtime.paths import portable_path

if TYPE_CHECKING:  # training imports this module
    pass


def mirror_symmetrise_model(src: str | os.PathLike[str], dst: str | os.PathLike[str], *,
                             force: bool = False) -> dict[str, Any]:
    """Write ``dst``: the DQN model file ``src`` with ``mirror_symmetric`` on, its weights untouched.

    The mirror-symmetric Q-network (:class:`ldvrl_bench.agents.networks.QNetwork`) adds no parameters, so
    a model trained without it is made symmetric by its config alone; ``derived_from`` in the new file
    names the source and its sha256 (the run's ``config.json`` still says how the weights were trained).

    Raises:
        ValueError: ``src`` is not a DQN model file or is already symmetric, or ``dst`` exists (no
            ``force``) or is ``src`` itself.
    """
    src_p, dst_p = Path(src), Path(dst)
    _, rec = load_model(src_p)  # refuses a damaged, unsafe or foreign file by name
    if rec["algo"] != "dqn":
        raise ValueError(f"{src_p} holds a {rec['algo']!r} agent; only a DQN's Q-network can be mirror-symmetrised")
    if rec["agent_config"].get("mirror_symmetric"):
        raise ValueError(f"{src_p} is already mirror-symmetric (agent_config.mirror_symmetric is true)")
    if dst_p.resolve() == src_p.resolve():
        raise ValueError(f"--out {dst_p} is the source model itself: name a new file")
    check_new_file(dst_p, force=force)
    out = dict(rec, agent_config={**rec["agent_config"], "mirror_symmetric": True},
               derived_from={"model": portable_path(src_p), "sha256": sha256_file(src_p),
                             "change": "agent_config.mirror_symmetric = true (same weights)"})
    dst_p.parent.mkdir(parents=True, exist_ok=True)
    save_torch_file(out, dst_p)
    load_model(dst_p)  # the written file rebuilds
    return {"model": str(dst_p), "sha256": sha256_file(dst_p), "derived_from": out["derived_from"]}


def _dqn_sources(srcs: list[str | os.PathLike[str]], dst: str | os.PathLike[str], force: bool, *, need: str,
                 item: str, done: str) -> tuple[list[Path], Path, list[dict[str, Any]]]:
    """The checked sources of a model derived from DQN model files (:func:`average_models`,
    :func:`ensemble_models`): two or more, each once, none of them the output, which must be new unless
    ``force``; each loaded (a damaged, unsafe or foreign file refused by name) and a DQN. Returns (source paths,
    output path, their records); ``need``, ``item`` and ``done`` word the errors."""
    paths, dst_p = [Path(s) for s in srcs], Path(dst)
    if len(paths) < 2:
        raise ValueError(f"give two or more {need} (got {len(paths)})")
    if len({p.resolve() for p in paths}) != len(paths):
        raise ValueError(f"a {item} is named twice: give each once")
    if dst_p.resolve() in {p.resolve() for p in paths}:
        raise ValueError(f"--out {dst_p} is one of the source models: name a new file")
    check_new_file(dst_p, force=force)
    recs = []
    for p in paths:
        _, rec = load_model(p)
        if rec["algo"] != "dqn":
            raise ValueError(f"{p} holds a {rec['algo']!r} agent; only DQN {item}s are {done}")
        recs.append(rec)
    return paths, dst_p, recs


def average_models(srcs: list[str | os.PathLike[str]], dst: str | os.PathLike[str], *,
                   force: bool = False) -> dict[str, Any]:
    """Write ``dst``: the uniform average of the Q-network weights of two or more snapshots of one DQN run.

    Why: the greedy policy of a run swings from snapshot to snapshot (docs/experiments/generalisation.md), so
    one snapshot chosen on a few validation episodes is a noisy draw; snapshots of one run late in training
    lie near each other in weight space, and their mean (stochastic weight averaging) is one policy that
    needs no choice among them. Only snapshots of one run are averaged (same run, agent, env and frame
    configs): two runs' networks share no basin, and their mean is no policy. The file is the latest
    snapshot's record with the averaged weights; ``derived_from`` names every source, its sha256 and episode.

    Raises:
        ValueError: fewer than two sources, a source that is no DQN model file or is of another run, a
            source named twice, or ``dst`` exists (no ``force``) or is a source.
    """
    import torch


    paths, dst_p, recs = _dqn_sources(srcs, dst, force, need="snapshots of one run to average", item="snapshot",
                                      done="averaged")
    for p, rec in zip(paths[1:], recs[1:], strict=True):
        for key in ("agent_config", "run_config", "env_config", "frame_spec"):
            if rec[key] != recs[0][key]:
                raise ValueError(f"{p} has another {key} than {paths[0]}: average snapshots of one run only")
    averaged: dict[str, Any] = {}
    for name, first in recs[0]["policy"]["q"].items():
        tensors = [rec["policy"]["q"][name] for rec in recs]
        if torch.is_floating_point(first):
            averaged[name] = torch.stack([t.to(torch.float64) for t in tensors]).mean(dim=0).to(first.dtype)
        elif any(not torch.equal(t, first) for t in tensors[1:]):
            raise ValueError(f"{name} (a {first.dtype} buffer) differs between the snapshots: it cannot be averaged")
        else:
            averaged[name] = first.clone()
    latest = max(range(len(recs)), key=lambda k: recs[k]["episode"])
    sources = [{"model": portable_path(p), "sha256": sha256_file(p), "episode": rec["episode"]}
               for p, rec in zip(paths, recs, strict=True)]
    out = dict(recs[latest], policy={**recs[latest]["policy"], "q": averaged},
               derived_from={"models": sources, "change": f"Q-network weights: the uniform mean of {len(paths)} "
                             "snapshots of one run"})
    dst_p.parent.mkdir(parents=True, exist_ok=True)
    save_torch_file(out, dst_p)
    load_model(dst_p)  # the written file rebuilds
    return {"model": str(dst_p), "sha256": sha256_file(dst_p), "derived_from": out["derived_from"]}


def ensemble_models(srcs: list[str | os.PathLike[str]], dst: str | os.PathLike[str], *, rule: str = "mean",
                    mirror: bool = False, force: bool = False) -> dict[str, Any]:
    """Write ``dst``: a Q-ensemble (:class:`ldvrl_bench.agents.networks.QEnsemble`) of two or more DQN models.

    Why: independently trained seeds of one setting fail on different episodes, and together (their mean Q-value, or
    their vote) they are one policy that needs no choice among them. The members must be seeds of one setting
    (``training.run_setting``: the same agent, env and wrappers, and the same frames; their seeds, budgets and
    episodes may differ). The file is the first source's record with ``agent_config.ensemble_members`` and
    ``ensemble_rule`` ("mean", "vote" or "cautious") set and the members' weights as ``members.K.*``;
    ``derived_from`` names every source, its sha256, episode and run seed. ``mirror`` sets ``ensemble_mirror``: each
    member also votes on the mirrored observation.

    Raises:
        ValueError: fewer than two sources, a source named twice, a source that is no plain (single-network)
            DQN model file or of another setting than the first, or ``dst`` exists (no ``force``) or is
            a source.
    """
    if rule not in ENSEMBLE_RULES:
        raise ValueError(f"unknown ensemble rule {rule!r}: choose one of {ENSEMBLE_RULES}")
    paths, dst_p, recs = _dqn_sources(srcs, dst, force, need="DQN models to ensemble", item="model",
                                      done="ensembled")
    for p, rec in zip(paths, recs, strict=True):
        if rec["agent_config"].get("ensemble_members", 1) != 1:
            raise ValueError(f"{p} is already an ensemble: give its single-network members")

    def setting(rec: dict[str, Any]) -> str:  # THE "seeds of one setting" key (what the suite pools by)
        return run_setting({"run": rec["run_config"], "agent": rec["agent_config"], "env": rec["env_config"]})[0]

    for p, rec in zip(paths[1:], recs[1:], strict=True):
        if rec["frame_spec"] != recs[0]["frame_spec"] or setting(rec) != setting(recs[0]):
            raise ValueError(f"{p} is of another setting than {paths[0]} (its agent, env, wrappers or frames "
                             f"differ): ensemble seeds of one setting only")
    members = {f"members.{k}.{name}": t for k, rec in enumerate(recs) for name, t in rec["policy"]["q"].items()}
    sources = [{"model": portable_path(p), "sha256": sha256_file(p), "episode": rec["episode"],
                "seed": rec["run_config"].get("seed")} for p, rec in zip(paths, recs, strict=True)]
    how = {"mean": "the mean Q-value", "vote": "the first-rank vote (ties by the mean Q)",
           "cautious": "the first-rank vote (ties by the mean Q), Hover where any member ranks it first"}[rule]
    if mirror:
        how += ", each member voting on the observation and on its left-right mirror image"
    out = dict(recs[0], agent_config={**recs[0]["agent_config"], "ensemble_members": len(paths), "ensemble_rule": rule,
                                      "ensemble_mirror": bool(mirror)},
               policy={**recs[0]["policy"], "q": members},
               derived_from={"models": sources, "change": f"Q-ensemble of {len(paths)} models: {how}"})
    dst_p.parent.mkdir(parents=True, exist_ok=True)
    save_torch_file(out, dst_p)
    load_model(dst_p)  # the written file rebuilds
    return {"model": str(dst_p), "sha256": sha256_file(dst_p), "derived_from": out["derived_from"]}


def ensemble_member(src: str | os.PathLike[str], index: int, dst: str | os.PathLike[str], *,
                    force: bool = False) -> dict[str, Any]:
    """Write ``dst``: member ``index`` of the Q-ensemble model file ``src`` as a plain single-network DQN model.

    Why: the ensemble (``weights/dqn-ensemble.pt``) is made of tuned single networks; one of them, flown alone, is
    the single network beside it (its cost and its score), without the member's own snapshot file. The file is
    ``src``'s record with ``agent_config.ensemble_members`` 1, ``ensemble_rule`` "mean" and ``ensemble_mirror``
    false, and the policy's Q-network the member's ``members.K.*`` tensors without the prefix. Where ``src``
    names its members (``derived_from.models``), the member's episode and run seed are restored and its entry
    is kept in the new ``derived_from`` (which names ``src``, its sha256 and ``index``).

    Raises:
        ValueError: ``src`` is no DQN model file or no ensemble, ``index`` is outside 0 .. members - 1, or
            ``dst`` exists (no ``force``) or is ``src`` itself.
    """
    src_p, dst_p = Path(src), Path(dst)
    _, rec = load_model(src_p)  # refuses a damaged, unsafe or foreign file by name
    if rec["algo"] != "dqn":
        raise ValueError(f"{src_p} holds a {rec['algo']!r} agent; only a DQN Q-ensemble has members")
    n = rec["agent_config"].get("ensemble_members", 1)
    if n == 1:
        raise ValueError(f"{src_p} is a single network, no ensemble (agent_config.ensemble_members is 1): "
                         f"it has no members to take")
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < n:
        raise ValueError(f"--index {index!r} is out of range: {src_p} has {n} members, 0 to {n - 1}")
    if dst_p.resolve() == src_p.resolve():
        raise ValueError(f"--out {dst_p} is the source model itself: name a new file")
    check_new_file(dst_p, force=force)
    prefix = f"members.{index}."
    q = {name[len(prefix):]: t for name, t in rec["policy"]["q"].items() if name.startswith(prefix)}
    derived: dict[str, Any] = {"model": portable_path(src_p), "sha256": sha256_file(src_p), "member": index,
                               "change": f"member {index} of a Q-ensemble of {n}, as a single network"}
    out = dict(rec, agent_config={**rec["agent_config"], "ensemble_members": 1, "ensemble_rule": "mean",
                                  "ensemble_mirror": False},
               policy={**rec["policy"], "q": q})
    sources = (rec.get("derived_from") or {}).get("models")
    if isinstance(sources, list) and len(sources) == n and isinstance(sources[index], dict):
        entry = sources[index]
        derived["source"] = entry
        if isinstance(entry.get("episode"), int):
            out["episode"] = entry["episode"]
        if "seed" in entry and isinstance(rec.get("run_config"), dict):
            out["run_config"] = {**rec["run_config"], "seed": entry["seed"]}
    out["derived_from"] = derived
    dst_p.parent.mkdir(parents=True, exist_ok=True)
    save_torch_file(out, dst_p)
    load_model(dst_p)  # the written file rebuilds
    return {"model": str(dst_p), "sha256": sha256_file(dst_p), "derived_from": derived}
