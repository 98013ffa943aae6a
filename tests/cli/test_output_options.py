"""Every output option of both command lines, enumerated from the command tree: each command that writes has
``--force`` (THE output rule, ``ldvrl_runtime.fileio.check_outputs``), except the commands listed in
``WITHOUT_FORCE``, whose outputs are resumed folders or files only they name, with the reason. A new
command with an output option fails here until it is classified."""

from __future__ import annotations

from collections.abc import Iterator

import typer.main

from ldvrl_bench.cli import app as bench_app
from ldvrl_runtime.cli import app as run_app

OUTPUT_OPTIONS = ("--out", "--sink-out", "--gif", "--models-out")

#: Commands that write without --force, and why.
WITHOUT_FORCE = {
    "ldvrl-bench ablation plan": "a resumable study folder",
    "ldvrl-bench ablation run": "a resumable study folder",
    "ldvrl-bench ablation report": "a resumed folder: its cells are kept per run and model file, a rerun rewrites "
                                   "only its own ablation.md/.csv/.png/.json",
    "ldvrl-bench reproduce": "a resumable job folder: the same command continues it, finished items are kept",
    "ldvrl-bench study run": "a resumable study folder",
    "ldvrl-bench sim serve": "a result record never replaced: an existing --out is refused before the vehicle starts",
    "ldvrl-bench sim compare": "a work folder of its own runs: an existing two-process.json is refused",
    "ldvrl-bench weights cfgs": "writes only its 8 cfg names, byte-identical on a rerun (--check compares "
                                "without writing), and merges manifest.json (other files' entries kept)",
    "ldvrl-bench dataset detect": "a resumable dataset folder (--resume)",
    "ldvrl-bench train-detector": "a run folder, continued with --resume, never replaced",
    "ldvrl-bench detector train": "a run folder, continued with --resume, never replaced",
    "ldvrl-bench agent distill": "a run folder, continued with --resume; a folder of another config or of other "
                                 "files is refused, never replaced",
}


def _walk(cmd: object, path: tuple[str, ...]) -> Iterator[tuple[str, object]]:
    subs = getattr(cmd, "commands", None)
    if subs is not None:
        for name, sub in subs.items():
            yield from _walk(sub, (*path, name))
    else:
        yield " ".join(path), cmd


def writers() -> dict[str, tuple[list[str], bool]]:
    out = {}
    for prog, app in (("ldvrl-bench", bench_app), ("ldvrl-run", run_app)):
        for name, cmd in _walk(typer.main.get_command(app), (prog,)):
            opts = [o for p in cmd.params for o in p.opts]
            outs = [o for o in opts if o in OUTPUT_OPTIONS]
            if outs:
                out[name] = (outs, "--force" in opts)
    return out


def test_every_writer_is_enumerated_and_has_force_or_a_reason():
    found = writers()
    assert "ldvrl-run" in found and found["ldvrl-run"] == (["--sink-out", "--out"], True)
    assert found["ldvrl-bench evaluate"] == (["--out"], True)
    assert found["ldvrl-bench bench quantize"] == (["--out", "--models-out"], True)
    missing = sorted(name for name, (_, force) in found.items() if not force and name not in WITHOUT_FORCE)
    assert missing == [], f"writers without --force and without a reason: {missing}"
    stale = sorted(name for name in WITHOUT_FORCE if name in found and found[name][1])
    assert stale == [], f"these have --force now: drop them from WITHOUT_FORCE: {stale}"
