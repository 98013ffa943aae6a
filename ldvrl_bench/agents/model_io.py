"""THE model-file format: ``save_model`` / ``load_model`` / ``ship_model``, and the one safe torch load.

A model file (``runs/NAME/model.pt``, ``weights/NAME.pt``) is a ``torch.save`` of plain data and
tensors only:

* ``algo`` ("dqn" / "ddpg"), ``episode`` (training episodes done);
* ``agent_config``, ``run_config``, ``frame_spec``, ``env_config``: the configs as JSON-able dicts
  (rebuilt with THE config rule, :func:`ldvrl_runtime.configs.config_from_dict`);
* ``policy``: the state dict of the network a deployed policy needs (DQN: the online Q-network).

Every torch file the project reads (model files and checkpoints) goes through :func:`load_torch_file`,
which uses ``torch.load(weights_only=True)``: tensors, dicts, lists and primitives only, so a crafted
file cannot run code when it is loaded (a pickle with a ``__reduce__`` payload is refused).
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from ldvrl_bench.agents.ddpg import DDPGAgent, DDPGConfig
from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
from ldvrl_bench.agents.protocol import Agent
from ldvrl_runtime.configs import config_from_dict
from ldvrl_runtime.detectors.model_files import update_dir_manifest
from ldvrl_runtime.fileio import atomic_open, write_json_atomic
from ldvrl_runtime.frames import FrameSpec

if TYPE_CHECKING:  # training imports this module
    from ldvrl_bench.agents.training import RunConfig

AgentConfig = DQNConfig | DDPGConfig
#: algorithm name -> (config class, agent class)
ALGORITHMS: dict[str, tuple[type[DQNConfig] | type[DDPGConfig], type[DQNAgent] | type[DDPGAgent]]] = {
    "dqn": (DQNConfig, DQNAgent), "ddpg": (DDPGConfig, DDPGAgent)}
ALGOS = tuple(ALGORITHMS)


def agent_config_from_dict(algo: str, d: dict[str, Any]) -> AgentConfig:
    """The agent config of ``algo`` from its dict form (THE config rule)."""
    if algo not in ALGORITHMS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    return ALGORITHMS[algo][0].from_dict(d)


def make_agent(algo: str, config: AgentConfig, spec: FrameSpec) -> Agent:
    """A fresh agent of ``algo`` with ``config`` for observations of ``spec``."""
    if algo not in ALGORITHMS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    cfg_cls, agent_cls = ALGORITHMS[algo]
    if type(config) is not cfg_cls:
        raise ValueError(f"algo {algo!r} needs a {cfg_cls.__name__}, got {type(config).__name__}")
    agent: Agent = agent_cls(config, spec)  # type: ignore[arg-type]
    return agent


def save_torch_file(obj: Any, path: Path) -> None:
    """``torch.save`` through THE atomic write."""
    with atomic_open(path, "wb") as fh:
        torch.save(obj, fh)


def load_torch_file(path: Path, what: str = "model file") -> Any:
    """``torch.load(path, weights_only=True)``; ValueError naming the file when missing, damaged or unsafe.

    ``weights_only=True`` rebuilds tensors and plain containers only: a file holding any other object
    (a pickled class, a ``__reduce__`` payload) is refused before anything in it runs.
    """
    if not path.is_file():
        raise ValueError(f"{what} missing: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises UnpicklingError (unsafe), RuntimeError / EOFError (damage)
        # torch says "Weights only load failed" for damage too; a refused object is an unsupported GLOBAL
        if isinstance(e, pickle.UnpicklingError) and "GLOBAL" in str(e):
            raise ValueError(f"{what} {path} holds objects other than tensors and plain data: refused "
                             f"(loading it could run code)") from e
        if isinstance(e, pickle.UnpicklingError):
            raise ValueError(f"{what} is not a torch file, or is corrupt or truncated: {path}") from e
        raise ValueError(f"{what} is corrupt or truncated: {path} ({type(e).__name__}: {e})") from e


def save_model(path: Path, agent: Agent, run_config: RunConfig, spec: FrameSpec, episode: int,
               env_config: dict[str, Any] | None = None) -> None:
    """The deployable policy: weights + the configs needed to rebuild the network and its env (atomic)."""
    save_torch_file({"algo": agent.algo, "agent_config": agent.config.to_dict(),
                     "run_config": run_config.to_dict(), "frame_spec": spec.to_dict(),
                     "env_config": env_config, "episode": episode, "policy": agent.policy_state_dict()}, path)


def load_model(path: str | os.PathLike[str]) -> tuple[Agent, dict[str, Any]]:
    """Rebuild the agent saved by :func:`save_model`; returns (agent, the saved record).

    Raises:
        ValueError: naming the file if it is missing, damaged, unsafe or not an ldvrl-bench model.
    """
    rec = load_torch_file(Path(path))
    try:
        algo = rec["algo"]
        cfg = agent_config_from_dict(algo, rec["agent_config"])
        spec = config_from_dict(FrameSpec, rec["frame_spec"])
        agent = make_agent(algo, cfg, spec)
        agent.load_policy_state_dict(rec["policy"])
    except (KeyError, TypeError, RuntimeError) as e:
        raise ValueError(f"model file {path} is not an ldvrl-bench model ({type(e).__name__}: {e})") from e
    return agent, rec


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
    from ldvrl_runtime.detectors.model_files import sha256_file
    from ldvrl_runtime.fileio import check_new_file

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
               derived_from={"model": str(src_p), "sha256": sha256_file(src_p),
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
    from ldvrl_runtime.fileio import check_new_file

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

    Why: the greedy policy of a run swings from snapshot to snapshot (docs/generalisation.md, phases 3-6), so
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

    from ldvrl_runtime.detectors.model_files import sha256_file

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
    sources = [{"model": str(p), "sha256": sha256_file(p), "episode": rec["episode"]}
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

    Why: independently trained seeds of one setting fail on different episodes, and together (their mean
    Q-value, or their vote) they are one policy that needs no choice among them (docs/generalisation.md,
    phase 7). The members must be seeds of one setting (``training.run_setting``: the same agent, env and
    wrappers, and the same frames; their seeds, budgets and episodes may differ). The file is the first
    source's record with ``agent_config.ensemble_members`` and ``ensemble_rule`` ("mean", "vote" or "cautious") set and
    the members' weights as ``members.K.*``; ``derived_from`` names every source, its sha256, episode and
    run seed. ``mirror`` sets ``ensemble_mirror``: each member also votes on the mirrored observation.

    Raises:
        ValueError: fewer than two sources, a source named twice, a source that is no plain (single-network)
            DQN model file or of another setting than the first, or ``dst`` exists (no ``force``) or is
            a source.
    """
    from ldvrl_bench.agents.networks import ENSEMBLE_RULES
    from ldvrl_runtime.detectors.model_files import sha256_file

    if rule not in ENSEMBLE_RULES:
        raise ValueError(f"unknown ensemble rule {rule!r}: choose one of {ENSEMBLE_RULES}")
    paths, dst_p, recs = _dqn_sources(srcs, dst, force, need="DQN models to ensemble", item="model",
                                      done="ensembled")
    for p, rec in zip(paths, recs, strict=True):
        if rec["agent_config"].get("ensemble_members", 1) != 1:
            raise ValueError(f"{p} is already an ensemble: give its single-network members")
    from ldvrl_bench.agents.training import run_setting

    def setting(rec: dict[str, Any]) -> str:  # THE "seeds of one setting" key (what the suite pools by)
        return run_setting({"run": rec["run_config"], "agent": rec["agent_config"], "env": rec["env_config"]})[0]

    for p, rec in zip(paths[1:], recs[1:], strict=True):
        if rec["frame_spec"] != recs[0]["frame_spec"] or setting(rec) != setting(recs[0]):
            raise ValueError(f"{p} is of another setting than {paths[0]} (its agent, env, wrappers or frames "
                             f"differ): ensemble seeds of one setting only")
    members = {f"members.{k}.{name}": t for k, rec in enumerate(recs) for name, t in rec["policy"]["q"].items()}
    sources = [{"model": str(p), "sha256": sha256_file(p), "episode": rec["episode"],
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


def ship_model(run_dir: str | os.PathLike[str] | None, weights_dir: str | os.PathLike[str], name: str,
               evaluation: dict[str, Any] | None = None,
               model_file: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """Copy a run's ``model.pt`` (or a model derived from several runs) and its config to ``weights_dir/NAME.pt``
    + ``NAME.json``; add both to ``weights_dir/manifest.json`` (merged: entries of other files are kept) with
    their sha256.

    Args:
        run_dir: the training run; None ships a *derived* model (``model_file`` written by ``weights
            ensemble``, ``average`` or ``mirror-symmetrise``: it belongs to no one run), whose ``NAME.json``
            keeps the file's own configs and its ``derived_from`` (every source model and its sha256) in
            place of a run's ``config.json`` and ``summary.json``.
        model_file: ship this model of the run instead of its final ``model.pt`` (a policy snapshot,
            ``snapshots/model-EPISODE.pt``, chosen on validation seeds); it must lie inside the run.
        evaluation: what the model was measured to do (e.g. :func:`ldvrl_bench.agents.suite.policy_evaluation`),
            kept in ``NAME.json`` under ``evaluation``; ``ldvrl-bench export`` copies it into the ONNX sidecar.

    Raises:
        ValueError: if the run has no model/config, a model without a run is not a derived one, or ``name``
            is not a plain file stem.
    """
    wd = Path(weights_dir)
    if not name or "/" in name or name.startswith("."):
        raise ValueError(f"name must be a plain file stem like 'dqn-depth-stack', got {name!r}")
    if run_dir is None:
        if model_file is None:
            raise ValueError("give a training run, or a derived model file (weights ensemble/average) to ship")
        model = Path(model_file)
        if not model.is_file():
            raise ValueError(f"cannot ship {model}: it does not exist")
        rec = load_model(model)[1]  # refuses a damaged model
        if "derived_from" not in rec:
            raise ValueError(f"{model} is one training run's model, not a derived one: give its run too")
        record: dict[str, Any] = {
            "source_run": None, "source_model": str(model), "derived_from": rec["derived_from"],
            # shaped as a run's config.json (its "config" block), so a reader finds one layout in either sidecar
            "config": {"kind": "derived-model", "config": {"run": rec["run_config"], "agent": rec["agent_config"],
                                                           "env": rec.get("env_config")}},
            "summary": None}
    else:
        run = Path(run_dir)
        model, cfg = (run / "model.pt" if model_file is None else Path(model_file)), run / "config.json"
        if model_file is not None and run.resolve() not in Path(model_file).resolve().parents:
            raise ValueError(f"--model {model_file} is not a file of the run {run}")
        for p in (model, cfg):
            if not p.is_file():
                raise ValueError(f"cannot ship {run}: {p} does not exist")
        load_model(model)  # refuse a damaged model
        summary = run / "summary.json"
        record = {"source_run": str(run), "source_model": str(model),
                  "config": json.loads(cfg.read_text(encoding="utf-8")),
                  "summary": json.loads(summary.read_text(encoding="utf-8")) if summary.is_file() else None}
    wd.mkdir(parents=True, exist_ok=True)
    dst_model, dst_cfg = wd / f"{name}.pt", wd / f"{name}.json"
    with open(model, "rb") as src, atomic_open(dst_model, "wb") as dst:
        shutil.copyfileobj(src, dst)
    if evaluation is not None:  # tied to these exact bytes: export copies it only for a model of this sha256
        from ldvrl_runtime.detectors.model_files import sha256_file

        record["model_sha256"] = sha256_file(dst_model)
        record["evaluation"] = evaluation
    write_json_atomic(dst_cfg, record)
    manifest = json.loads(update_dir_manifest(wd, [dst_model.name, dst_cfg.name]).read_text(encoding="utf-8"))
    return {p.name: manifest["files"][p.name] for p in (dst_model, dst_cfg)}


def shipped_evaluation(model_file: Path, model_sha256: str) -> dict[str, Any] | None:
    """The ``evaluation`` that :func:`ship_model` recorded beside ``model_file`` (``NAME.json``), if that
    sidecar says it was measured on a file of ``model_sha256``; else None."""
    side = model_file.with_suffix(".json")
    if model_file.suffix != ".pt" or not side.is_file():
        return None
    try:
        record = json.loads(side.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(record, dict) or record.get("model_sha256") != model_sha256:
        return None
    ev = record.get("evaluation")
    return ev if isinstance(ev, dict) else None
