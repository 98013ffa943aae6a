"""One trial of a study, as a plain function of a plain dict (so that a Ray worker runs exactly what the serial
executor runs): train the variant at its seed, or take the candidate's model or baseline, then fly it on the
study's validation split.

A trial task (:func:`tasks_of`) is ``{"name", "kind": "train" | "distill" | "model" | "policy", "options"
(train options with the seed; a distillation's ``{"distill_set", "seed"}``), "model", "policy", "validate"
({"split", "conditions", "episodes"}), "run_dir", "threads", "config_key", "key"}``. ``config_key`` is the sha256 of
everything that makes the trial this trial (its config and its judging), ``key`` that and the code version: a
finished trial whose record holds the same key is never run again; one whose config is the same but whose
code is older still reports (its record says so).

A training trial resumes its own run folder: a study killed mid-trial continues that trial from its last
checkpoint, exactly as ``ldvrl-bench train --resume`` would (a distillation from its last finished round).
"""

from __future__ import annotations

import hashlib
import shutil
from functools import cache
from pathlib import Path
from typing import Any

import ldvrl_runtime
from ldvrl_bench.agents.common import set_torch_threads
from ldvrl_bench.evaluation.evaluate import summarize
from ldvrl_bench.evaluation.suite import run_suite
from ldvrl_bench.runs.config import new_run_configs
from ldvrl_bench.studies.spec import StudySpec, canonical
from ldvrl_bench.training.distill import distill, distill_config
from ldvrl_bench.training.loop import train
from ldvrl_runtime.detectors.model_files import sha256_file
from ldvrl_runtime.paths import checkout_root

Task = dict[str, Any]
#: The training-summary fields a trial's record keeps (the run folder keeps the rest).
TRAINING_FIELDS = ("episodes", "global_step", "mean_length_last_50", "success_rate_last_50")


@cache
def code_version() -> str:
    """sha256 over the source of both packages (every ``.py`` file, by relative path): what a trial's key
    holds, so a trial is run again when the code that runs it changed, and only then."""
    h = hashlib.sha256()
    for root in (Path(__file__).resolve().parents[1], Path(ldvrl_runtime.__path__[0])):
        for f in sorted(root.rglob("*.py")):
            if "__pycache__" in f.parts:
                continue
            h.update(f.relative_to(root.parent).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def resolve_model(path: str) -> Path:
    """A candidate's model file: as given, else relative to the checkout (``weights/NAME.pt``)."""
    p = Path(path)
    if not p.is_absolute() and not p.exists() and checkout_root() is not None:
        p = checkout_root() / p  # type: ignore[operator]
    if not p.is_file():
        raise ValueError(f"model file {path} does not exist")
    return p


def tasks_of(spec: StudySpec, trials_dir: Path, threads: int = 1) -> list[Task]:
    """The study's trials as tasks, in spec order (variants x seeds, then candidates)."""
    validate = {"split": spec.validate.split, "conditions": list(spec.validate.conditions),
                "episodes": spec.validate.episodes, "env": spec.train.get("env", "uav")}
    tasks: list[Task] = []
    for v in spec.variants:
        for seed in v.seeds:
            name = f"{v.name}-s{seed}"
            kind = "distill" if v.options.get("recipe", "rl") == "distill" else "train"
            options = {"distill_set": list(v.options.get("distill_set", ())), "seed": seed} if kind == "distill" \
                else {**v.options, "seed": seed}
            tasks.append({"name": name, "kind": kind, "variant": v.name, "options": options,
                          "validate": validate, "run_dir": str(trials_dir / name / "run"), "threads": threads})
    for c in spec.candidates:
        kind = "model" if c.model is not None else "policy"
        task: Task = {"name": c.name, "kind": kind, "variant": c.name, "validate": validate,
                      "run_dir": None, "threads": threads}
        if c.model is not None:
            model = resolve_model(c.model)
            task.update(model=str(model), model_sha256=sha256_file(model))
        else:
            task["policy"] = c.policy
        tasks.append(task)
    for t in tasks:
        identity = {k: v for k, v in t.items() if k not in ("run_dir", "threads", "model")}
        t["config_key"] = hashlib.sha256(canonical({"trial": identity}).encode()).hexdigest()
        t["key"] = hashlib.sha256(canonical({"trial": identity, "code": code_version()}).encode()).hexdigest()
    return tasks


def judge(runs: list[str], policies: list[str], judging: dict[str, Any]) -> dict[str, Any]:
    """Fly ``runs`` (model files) or baseline ``policies`` on a split's conditions; the suite's cells and, per
    policy, the summary pooled over its conditions (what selection reads)."""
    res = run_suite("generalisation", runs=runs, policies=policies, episodes=judging["episodes"],
                    split=judging["split"], conditions=judging["conditions"], env=judging.get("env", "uav"),
                    log=False)
    pooled = {}
    for label in res["policies"]:
        episodes = [e for c in res["cells"] if c["policy"] == label for e in c["episodes"]]
        pooled[label] = summarize(episodes)
    return {"split": judging["split"], "conditions": judging["conditions"], "episodes": judging["episodes"],
            "cells": res["cells"], "pooled": pooled}


def run_trial(task: Task) -> dict[str, Any]:
    """Run one trial (train if it is a training trial, then judge it on its validation split).

    Returns:
        {"name", "key", "model", "model_sha256", "training" (a training trial's summary fields), "validation"
        ({"summary": pooled over its conditions, "cells": per condition, with every episode})}.
    """
    set_torch_threads(int(task.get("threads", 1)))
    training = None
    if task["kind"] == "train":
        run_dir = Path(task["run_dir"])
        resume = (run_dir / "checkpoints" / "LATEST").is_file()
        if run_dir.exists() and not resume:  # killed before its first checkpoint: the study's own folder
            shutil.rmtree(run_dir)
        rc, cfg = new_run_configs(**task["options"])
        res = train(rc, cfg, run_dir, resume=resume, progress=False)
        training = {k: res.summary.get(k) for k in TRAINING_FIELDS if k in res.summary}
        training["wall_s"] = res.summary.get("time_s", {}).get("wall_s")
        model: str | None = str(run_dir / "model.pt")
    elif task["kind"] == "distill":
        run_dir = Path(task["run_dir"])
        recipe = distill_config(task["options"]["distill_set"], seed=task["options"]["seed"],
                                threads=int(task.get("threads", 1)))
        made = distill(recipe, run_dir, resume=(run_dir / "distill.json").is_file(), progress=False)
        training = {"rounds": len(made["rounds"]), "states": made["states"],
                    "agreement_last_round": made["rounds"][-1]["agreement"], "wall_s": made["time_s"]["wall_s"]}
        model = str(run_dir / "model.pt")
    elif task["kind"] == "model":
        model = task["model"]
    else:
        model = None
    runs, policies = ([model], []) if model is not None else ([], [task["policy"]])
    judged = judge(runs, policies, task["validate"])
    label = next(iter(judged["pooled"]))
    return {"name": task["name"], "key": task["key"], "config_key": task["config_key"], "model": model,
            "model_sha256": sha256_file(Path(model)) if model is not None else None, "training": training,
            "validation": {"summary": judged["pooled"][label], "cells": judged["cells"]}}


def suite_condition_task(task: Task) -> dict[str, Any]:
    """One condition of ``evaluate --suite --executor ray``: its cells flown and kept in ``task["out"]/cells``
    (the suite's own cell files, so the final pass over every condition finds them done)."""
    set_torch_threads(int(task.get("threads", 1)))
    res = run_suite(task["suite"], runs=task["runs"], policies=task["policies"], episodes=task["episodes"],
                    split=task["split"], env=task["env"], env_overrides=task["env_overrides"],
                    n_boot=task["n_boot"], out_dir=Path(task["out"]), log=False, conditions=[task["condition"]])
    return {"condition": task["condition"], "cells": len(res["cells"])}
