"""THE results store of a study: one folder per study (default ``$LDVRL_CACHE_DIR/studies/NAME``, never the
source tree), every file written atomically.

Layout of ``DIR``:

* ``spec.toml``: a copy of the spec (what the report's rerun command names);
* ``study.json``: the result envelope (machine, versions) around the spec's text and sha256, the budget and
  the code version of the first run; a rerun with another spec or budget is refused (one folder, one study);
* ``trials/NAME/record.json``: a finished trial (its key, model sha256, training summary, validation summary,
  attempts, machine); ``trials/NAME/validation.json``: its validation cells with every episode;
  ``trials/NAME/run/``: a training trial's run folder (checkpoints: a killed trial resumes);
  ``trials/NAME/failed.json``: a trial that failed every attempt, with its last error;
* ``choice.json``: the selection (validation only); ``test.json``: the one read of the sealed test split;
* ``runs.jsonl``: every ``study run`` (executor, trials run, wall clock, machine);
* ``ledger.jsonl``: every test read (:mod:`ldvrl_bench.studies.ledger`);
* ``report.md``, ``report.html`` (self-contained), ``table.csv``, ``figure.png``;
* ``.lock``: held (advisory ``flock``) while a ``study run`` writes, so a second writer is refused.
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ldvrl_runtime.fileio import write_json_atomic, write_text_atomic
from ldvrl_runtime.paths import cache_dir
from ldvrl_runtime.provenance import machine_info, read_json_key, result_record

STUDY_FILE = "study.json"
SPEC_COPY = "spec.toml"
TRIALS_DIR = "trials"
RECORD = "record.json"
FAILED = "failed.json"
CHOICE = "choice.json"
TEST = "test.json"
RUNS_LOG = "runs.jsonl"


def default_store(name: str) -> Path:
    """Where study ``name`` keeps its results when no ``--out`` is given."""
    return cache_dir() / "studies" / name


@contextmanager
def study_lock(directory: Path) -> Iterator[None]:
    """Hold ``DIR/.lock`` for the block; ValueError naming the holder's PID if another process holds it."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / ".lock"
    fh = open(path, "a+", encoding="utf-8")  # noqa: SIM115 (held for the block)
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "?"
            raise ValueError(f"study folder {directory} is in use by another study run (pid {holder}): wait for it "
                             f"or stop it") from None
        fh.seek(0)
        fh.truncate()
        fh.write(str(os.getpid()))
        fh.flush()
        yield
    finally:
        fh.close()


class Store:
    """Reads and writes one study folder."""

    def __init__(self, directory: Path) -> None:
        self.dir = Path(directory)

    def trial_dir(self, name: str) -> Path:
        return self.dir / TRIALS_DIR / name

    def open_study(self, spec_text: str, spec_sha256: str, name: str, budget: str | None, code: str) -> None:
        """Write ``study.json`` for a new folder; for an existing one, refuse another study or budget."""
        path = self.dir / STUDY_FILE
        if path.is_file():
            have = read_json_key(path, "config", "study record")
            if have.get("spec_sha256") != spec_sha256 or have.get("budget") != budget:
                raise ValueError(f"{self.dir} holds another study ({have.get('name')!r}, budget "
                                 f"{have.get('budget')!r}, spec sha256 {str(have.get('spec_sha256'))[:12]}): rerun "
                                 f"it with the same spec and budget, or choose another --out")
            return
        if self.dir.is_dir() and any(p.name != ".lock" for p in self.dir.iterdir()):
            raise ValueError(f"--out {self.dir} is a non-empty folder that holds no study ({STUDY_FILE}): choose a "
                             f"new one")
        write_text_atomic(self.dir / SPEC_COPY, spec_text)  # the rerun command names this copy
        write_json_atomic(path, result_record("study", {"status": "started"}, config={
            "name": name, "spec": spec_text, "spec_sha256": spec_sha256, "budget": budget, "code_version": code}))

    def study(self) -> dict[str, Any]:
        path = self.dir / STUDY_FILE
        if not path.is_file():
            raise ValueError(f"{self.dir} holds no study ({STUDY_FILE} missing): give the --out of a study run")
        return dict(read_json_key(path, "config", "study record"))

    def record(self, name: str) -> dict[str, Any] | None:
        path = self.trial_dir(name) / RECORD
        return dict(read_json_key(path, "results", "trial record")) if path.is_file() else None

    def failure(self, name: str) -> dict[str, Any] | None:
        path = self.trial_dir(name) / FAILED
        return dict(read_json_key(path, "results", "trial failure")) if path.is_file() else None

    def write_record(self, task: dict[str, Any], result: dict[str, Any]) -> dict[str, Any]:
        """The finished trial's record (summaries) and its validation cells (every episode), atomically; a
        failure recorded by an earlier attempt is removed."""
        d = self.trial_dir(task["name"])
        d.mkdir(parents=True, exist_ok=True)
        validation = result["validation"]
        write_json_atomic(d / "validation.json", {"cells": validation["cells"]})
        rec = {k: v for k, v in result.items() if k != "validation"}
        rec["validation"] = {"summary": validation["summary"],
                             "cells": [{"condition": c["condition"], "summary": c["summary"]}
                                       for c in validation["cells"]]}
        rec["variant"] = task["variant"]
        rec["kind"] = task["kind"]
        write_json_atomic(d / RECORD, result_record("study-trial", rec, config={
            k: v for k, v in task.items() if k not in ("run_dir",)}))
        (d / FAILED).unlink(missing_ok=True)
        return rec

    def write_failure(self, task: dict[str, Any], error: str, attempts: int) -> None:
        d = self.trial_dir(task["name"])
        d.mkdir(parents=True, exist_ok=True)
        write_json_atomic(d / FAILED, result_record("study-trial-failed", {
            "name": task["name"], "key": task["key"], "error": error, "attempts": attempts}, config=task))

    def log_run(self, entry: dict[str, Any]) -> None:
        """Append one ``study run`` (its executor, trials run, wall clock, machine) to ``runs.jsonl``."""
        line = json.dumps({**entry, "machine": machine_info(),
                           "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}, sort_keys=True)
        with open(self.dir / RUNS_LOG, "a", encoding="utf-8") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def runs(self) -> list[dict[str, Any]]:
        path = self.dir / RUNS_LOG
        if not path.is_file():
            return []
        return [json.loads(ln) for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]

    def validation_episodes(self, name: str) -> list[dict[str, Any]]:
        cells = json.loads((self.trial_dir(name) / "validation.json").read_text(encoding="utf-8"))["cells"]
        return [e for c in cells for e in c["episodes"]]

    def set_aside(self, name: str) -> Path:
        """Move a trial whose key changed (its config or the code did) to ``NAME.superseded-K``; nothing is
        deleted. Returns where it went."""
        src = self.trial_dir(name)
        k = 1
        while src.with_name(f"{name}.superseded-{k}").exists():
            k += 1
        dst = src.with_name(f"{name}.superseded-{k}")
        src.rename(dst)
        return dst
