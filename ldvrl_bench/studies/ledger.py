"""THE sealed-test ledger: every read of a test split, recorded before it happens, and the rule that a split
judges one candidate.

A study's ``ledger.jsonl`` (append-only, one JSON object a line, fsynced), and the machine's
(``$LDVRL_CACHE_DIR/ledger.jsonl``, every study's reads), hold one entry per read of a test split: the split,
the candidate's name, the sha256 of every model file it flies, the time and who asked (user, host, process,
command). :meth:`Ledger.check_read` refuses a read of a split that has already judged a *different*
candidate (another name or other model bytes): a result read after a choice was informed by the
same split is optimistic, so a new candidate needs a fresh split (declare another test split in the spec).
Reading the same candidate again is allowed and counted as one more look. Selection never reads a test
split at all (the spec refuses a selection on one, and :func:`ldvrl_bench.evaluation.selection.score_table`
refuses test-split records).
"""

from __future__ import annotations

import getpass
import json
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any

from ldvrl_runtime.paths import cache_dir

LEDGER_NAME = "ledger.jsonl"


def _who() -> str:
    try:
        user = getpass.getuser()
    except (KeyError, OSError):  # no user name in a container
        user = str(os.getuid()) if hasattr(os, "getuid") else "?"
    return f"{user}@{socket.gethostname()} pid {os.getpid()}: {' '.join(sys.argv[:3])}"


def machine_ledger_path() -> Path:
    """The ledger of every study run on this machine (``$LDVRL_CACHE_DIR/ledger.jsonl``): a split read by one
    study's candidate is spent for every other study here too."""
    return cache_dir() / LEDGER_NAME


class Ledger:
    """The reads of test splits in one study folder (``DIR/ledger.jsonl``), checked against the machine's
    ledger too (``shared``; None checks the study's alone)."""

    def __init__(self, directory: Path, shared: Path | None = None) -> None:
        self.path = Path(directory) / LEDGER_NAME
        self.shared = shared

    def entries(self, path: Path | None = None) -> list[dict[str, Any]]:
        """Every recorded read (of this study, or of ``path``), oldest first; ValueError naming the file if a
        line is damaged."""
        path = self.path if path is None else path
        if not path.is_file():
            return []
        out = []
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            if not line.strip():
                continue
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                raise ValueError(f"ledger {path} line {n} is damaged: the study's test reads cannot be "
                                 f"verified; restore the file from a backup") from None
        return out

    def check_read(self, split: str, candidate: str, model_sha256: list[str]) -> None:
        """ValueError when ``split`` has already judged another candidate than (``candidate``, its models), in
        this study or (with a machine ledger) in any study of this machine."""
        everywhere = self.entries() + (self.entries(self.shared) if self.shared is not None else [])
        for e in everywhere:
            if e["split"] == split and (e["candidate"] != candidate or sorted(e["models"]) != sorted(model_sha256)):
                raise ValueError(
                    f"test split {split!r} has already judged candidate {e['candidate']!r} ({e['time']}): a different "
                    f"candidate ({candidate!r}) cannot be read on it; declare a fresh test split in the spec")

    def record_read(self, split: str, candidate: str, model_sha256: list[str]) -> dict[str, Any]:
        """Check, then append the read (before any episode is flown: a read that fails half-way still counts)."""
        self.check_read(split, candidate, model_sha256)
        entry = {"split": split, "candidate": candidate, "models": sorted(model_sha256),
                 "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "who": _who()}
        for path in (self.path, self.shared):
            if path is None:
                continue
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "a", encoding="utf-8") as fh:
                fh.write(json.dumps({**entry, "study": str(self.path.parent)}, sort_keys=True) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
        return entry

    def looks(self) -> dict[str, dict[str, int]]:
        """Per test split: ``{"reads": N, "candidates": K}`` (K distinct candidates judged; 1 under the rule)."""
        out: dict[str, dict[str, Any]] = {}
        for e in self.entries():
            d = out.setdefault(e["split"], {"reads": 0, "candidates": set()})
            d["reads"] += 1
            d["candidates"].add((e["candidate"], tuple(e["models"])))
        return {s: {"reads": d["reads"], "candidates": len(d["candidates"])} for s, d in out.items()}
