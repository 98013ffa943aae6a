"""Running a study end to end: trials (serial or on Ray) -> records in the store -> selection on the validation
split -> one read of the sealed test split for the chosen candidate (recorded in the ledger first) -> report.

:func:`run_study` is resumable: a finished trial (a record with the same key) is kept, a trial killed
mid-training resumes from its checkpoint, a trial whose config or code changed is set aside and run again,
and a failed trial is retried (``retries``) and then reported, never dropped. Rerun the same command to
continue a killed study.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ldvrl_bench.agents.common import set_torch_threads
from ldvrl_bench.evaluation.evaluate import summarize
from ldvrl_bench.studies.executor import RayExecutor, SerialExecutor
from ldvrl_bench.studies.ledger import Ledger, machine_ledger_path
from ldvrl_bench.studies.spec import StudySpec
from ldvrl_bench.studies.store import CHOICE, TEST, TRIALS_DIR, Store, study_lock
from ldvrl_bench.studies.trials import code_version, judge, resolve_model, run_trial, tasks_of
from ldvrl_runtime.errors import Interrupted
from ldvrl_runtime.fileio import write_json_atomic
from ldvrl_runtime.provenance import read_json_key, result_record
from ldvrl_runtime.stats import bootstrap_ci


def _say(log: Any, msg: str) -> None:
    stream = sys.stderr if log is None else log
    if stream:
        print(msg, file=stream, flush=True)


def trial_states(spec: StudySpec, store: Store) -> list[dict[str, Any]]:
    """Per trial: name, variant, state ("done", "failed", "pending") and its record or failure."""
    out = []
    for task in tasks_of(spec, store.dir / TRIALS_DIR):
        rec, fail = store.record(task["name"]), store.failure(task["name"])
        if rec is not None and rec.get("config_key") == task["config_key"]:
            out.append({"name": task["name"], "variant": task["variant"], "state": "done", "record": rec,
                        "current_code": rec.get("key") == task["key"]})
        elif fail is not None and fail.get("key") == task["key"]:
            out.append({"name": task["name"], "variant": task["variant"], "state": "failed", "failure": fail})
        else:
            out.append({"name": task["name"], "variant": task["variant"], "state": "pending",
                        "stale": rec is not None})
    return out


def candidates(spec: StudySpec, store: Store) -> list[dict[str, Any]]:
    """Per candidate (a variant over its seeds, or a model candidate; baselines and ``reference`` models are
    references, not candidates) whose every trial is done: its validation summary pooled over its trials' episodes."""
    states = trial_states(spec, store)
    names = [v.name for v in spec.variants] + [c.name for c in spec.candidates if not c.reference]
    out = []
    for name in names:
        mine = [s for s in states if s["variant"] == name]
        if not mine or any(s["state"] != "done" for s in mine):
            continue
        episodes = [e for s in mine for e in store.validation_episodes(s["name"])]
        out.append({"candidate": name, "trials": [s["name"] for s in mine],
                    "models": [s["record"]["model_sha256"] for s in mine],
                    "model_files": [s["record"]["model"] for s in mine],
                    "summary": summarize(episodes),
                    "per_trial": {s["name"]: s["record"]["validation"]["summary"][spec.select_metric] for s in mine}})
    return out


def select(spec: StudySpec, store: Store) -> dict[str, Any] | None:
    """THE selection rule of a study: the candidate with the highest pooled validation ``metric``, ties broken
    by the higher lower CI bound, then by name. Reads validation episodes only. None when no candidate is
    complete."""
    cands = candidates(spec, store)
    if not cands:
        return None
    m = spec.select_metric

    def rank(c: dict[str, Any]) -> tuple[float, float]:
        return (c["summary"][m], c["summary"][f"{m}_ci95"][0])

    best = sorted(cands, key=lambda c: c["candidate"])
    best = sorted(best, key=rank, reverse=True)
    return {"metric": m, "split": spec.validate.split, "chosen": best[0]["candidate"],
            "table": [{k: c[k] for k in ("candidate", "trials", "models", "summary", "per_trial")} for c in best],
            "rule": f"highest pooled validation {m}, then highest lower 95% bound, then name"}


def read_test(spec: StudySpec, store: Store, choice: dict[str, Any]) -> dict[str, Any]:
    """The one read of the sealed test split for the chosen candidate (ledger first), beside the spec's
    baselines and reference models on the same episodes; the ledger's one-candidate rule is for the chosen one."""
    assert spec.test is not None
    chosen = next(c for c in candidates(spec, store) if c["candidate"] == choice["chosen"])
    ledger = Ledger(store.dir, shared=machine_ledger_path())
    ledger.record_read(spec.test.split, chosen["candidate"], chosen["models"])
    judging = {"split": spec.test.split, "conditions": list(spec.test.conditions), "episodes": spec.test.episodes,
               "env": spec.train.get("env", "uav")}
    baselines = [c.policy for c in spec.candidates if c.policy is not None]
    references = {c.name: str(resolve_model(c.model)) for c in spec.candidates if c.reference and c.model is not None}
    res = judge(chosen["model_files"] + [m for m in references.values() if m not in chosen["model_files"]],
                [p for p in baselines if p is not None], judging)
    # every flown model named as the study names it (its trial, or the reference's name), not by its file: the
    # record then names no folder of the machine that flew it
    ref_label = {m: name for name, m in references.items()}
    label = {**ref_label, **dict(zip(chosen["model_files"], chosen["trials"], strict=True))}
    episodes = [e for c in res["cells"] if c["policy"] in chosen["model_files"] for e in c["episodes"]]
    by_condition = {}
    for cond in judging["conditions"]:
        mine = [e for c in res["cells"] if c["policy"] in chosen["model_files"] and c["condition"] == cond
                for e in c["episodes"]]
        by_condition[cond] = summarize(mine)
    return {"split": spec.test.split, "candidate": chosen["candidate"], "models": chosen["models"],
            "summary": summarize(episodes), "conditions": by_condition,
            "trials": {label[m]: res["pooled"][m] for m in chosen["model_files"]},
            "baselines": {ref_label.get(p, p): res["pooled"][p] for p in res["pooled"]
                          if p not in chosen["model_files"]},
            "cells": [{"policy": label.get(c["policy"], c["policy"]), "condition": c["condition"],
                       "summary": c["summary"]} for c in res["cells"]]}


def run_study(spec: StudySpec, out: Path, *, executor: SerialExecutor | RayExecutor, budget: str | None = None,
              threads: int = 1, log: Any = None, read_test_split: bool = True,
              only: Sequence[str] = ()) -> dict[str, Any]:
    """Run (or continue) ``spec`` in ``out``; returns the study's status (:func:`status`).

    ``only`` runs just the named trials (the choice and the test read wait until every trial is done);
    ``read_test_split`` False stops after the choice."""
    spec = spec.with_budget(budget)
    # the test read flies in this process: without this its torch ran on every core, and on a shared machine it
    # starved the trials of a second study (each trial sets its own threads; the driver did not)
    set_torch_threads(threads)
    store = Store(out)
    with study_lock(store.dir):
        store.open_study(spec.source, spec.sha256, spec.name, budget, code_version())
        tasks = tasks_of(spec, store.dir / TRIALS_DIR, threads=threads)
        unknown = sorted(set(only) - {t["name"] for t in tasks})
        if unknown:
            raise ValueError(f"--only {unknown[0]!r} is not a trial of study {spec.name!r}: choose from "
                             f"{[t['name'] for t in tasks]}")
        todo = []
        for task in tasks:
            if only and task["name"] not in only:
                continue
            rec = store.record(task["name"])
            if rec is not None and rec.get("key") == task["key"]:
                continue
            if rec is not None:  # its config or the code changed: run it again, keeping the old one
                _say(log, f"{task['name']}: config or code changed since it ran; old trial kept at "
                          f"{store.set_aside(task['name']).name}")
            todo.append(task)
        n = len(tasks)
        done = sum(1 for t in tasks if (r := store.record(t["name"])) is not None and r.get("key") == t["key"])
        later = n - done - len(todo)  # trials --only leaves for another run
        _say(log, f"study {spec.name}: {n} trial{'s' if n != 1 else ''}, {done} done before, {len(todo)} to run"
                  + (f", {later} left for a later run (--only)" if later else "") + f" ({executor.name} executor)")
        t0 = time.perf_counter()
        count = {"done": done}

        def on_done(task: dict[str, Any], result: dict[str, Any]) -> None:
            rec = store.write_record(task, result)
            count["done"] += 1
            s = rec["validation"]["summary"]
            _say(log, f"[{count['done']}/{n}] {task['name']}: done (attempt {rec['attempts']}, "
                      f"{time.perf_counter() - t0:.0f} s in): validation success {s['success_rate']:.2f}, "
                      f"mean length {s['mean_length']:.1f}")

        def on_failed(task: dict[str, Any], error: str, attempts: int) -> None:
            store.write_failure(task, error, attempts)
            _say(log, f"{task['name']}: FAILED after {attempts} attempt{'s' if attempts != 1 else ''}: {error}")

        run = {"executor": executor.name, "address": getattr(executor, "address", None), "trials_run": len(todo),
               "trials_done_before": done, "budget": budget}
        try:
            executor.run(todo, run_trial, on_done, on_failed)
        except Interrupted as exc:  # every finished trial is already recorded; the ones in flight resume
            store.log_run({**run, "trials_run": count["done"] - done, "wall_s": time.perf_counter() - t0,
                           "interrupted": True, "reason": exc.reason})
            raise exc.with_message(f"{count['done']} of {n} trials done and kept in {store.dir}; the same command "
                                   f"continues the study") from None
        store.log_run({**run, "wall_s": time.perf_counter() - t0})
        states = trial_states(spec, store)
        if all(s["state"] == "done" for s in states):
            choice = select(spec, store)
            if choice is not None:
                write_json_atomic(store.dir / CHOICE, result_record("study-choice", choice,
                                                                    config={"study": spec.name}))
                if spec.test is not None and read_test_split and not (store.dir / TEST).is_file():
                    _say(log, f"chosen on {spec.validate.split}: {choice['chosen']}; reading the sealed "
                              f"{spec.test.split} split once")
                    write_json_atomic(store.dir / TEST, result_record("study-test", read_test(spec, store, choice),
                                                                      config={"study": spec.name}))
        return status(spec, store)


def status(spec: StudySpec, store: Store) -> dict[str, Any]:
    """The study's state: trials by state, the choice, the test read, and looks per split."""
    states = trial_states(spec, store)
    choice = read_json_key(store.dir / CHOICE, "results", "study choice") if (store.dir / CHOICE).is_file() else None
    test = read_json_key(store.dir / TEST, "results", "study test") if (store.dir / TEST).is_file() else None
    return {"name": spec.name, "dir": str(store.dir),
            "trials": [{k: v for k, v in s.items() if k in ("name", "variant", "state", "current_code")}
                       for s in states],
            "counts": {k: sum(s["state"] == k for s in states) for k in ("done", "failed", "pending")},
            "failures": {s["name"]: s["failure"]["error"] for s in states if s["state"] == "failed"},
            "choice": choice, "test": test, "looks": Ledger(store.dir).looks(), "runs": store.runs(),
            "validation_candidates": len(candidates(spec, store))}


def spread_over_seeds(values: list[float], seed: int = 0) -> tuple[float, float, float]:
    """(mean, lo, hi): a 95% bootstrap band of the mean over seeds (THE bootstrap CI); one value: no band."""
    if len(values) == 1:
        return values[0], values[0], values[0]
    lo, hi = bootstrap_ci(values, n_boot=2_000, seed=seed)
    return float(sum(values) / len(values)), lo, hi
