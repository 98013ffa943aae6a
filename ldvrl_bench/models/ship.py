"""Shipping a model: a run's (or a derived) model file and its record copied into ``weights/`` with the
folder's sha256 manifest, and the evaluation recorded beside it (``ldvrl-bench ship-agent``).

A model is shipped once per study, in one commit, with its manifest (docs/agents.md, "Shipping a model").
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ldvrl_bench.runs.model_files import load_model
from ldvrl_runtime.detectors.model_files import sha256_file, update_dir_manifest
from ldvrl_runtime.fileio import atomic_open, write_json_atomic
from ldvrl_runtime.paths import portable_path

if TYPE_CHECKING:  # training imports this module
    pass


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
        evaluation: what the model was measured to do (e.g. :func:`ldvrl_bench.evaluation.suite.policy_evaluation`),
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
            "source_run": None, "source_model": portable_path(model), "derived_from": rec["derived_from"],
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
        record = {"source_run": portable_path(run), "source_model": _path_in_run(run, model),
                  "config": json.loads(cfg.read_text(encoding="utf-8")),
                  "summary": json.loads(summary.read_text(encoding="utf-8")) if summary.is_file() else None}
    wd.mkdir(parents=True, exist_ok=True)
    dst_model, dst_cfg = wd / f"{name}.pt", wd / f"{name}.json"
    with open(model, "rb") as src, atomic_open(dst_model, "wb") as dst:
        shutil.copyfileobj(src, dst)
    if evaluation is not None:  # tied to these exact bytes: export copies it only for a model of this sha256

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


def _path_in_run(run: Path, model: Path) -> str:
    """``model`` as shipped metadata names it: inside its run as ``RUN_NAME/relative/path`` (the run folder's
    portable name first), so the record says which snapshot of which run it is without a machine path."""
    try:
        rel = model.resolve().relative_to(run.resolve())
    except ValueError:
        return portable_path(model)
    return f"{portable_path(run)}/{rel.as_posix()}"
