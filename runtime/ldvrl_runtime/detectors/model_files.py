"""Integrity of model files: sha256, per-file sidecar manifests and the shipped-files manifest.

Two kinds of manifest, both JSON:

* A **sidecar** ``<file>.manifest.json`` next to every generated weights/ONNX file, written by
  ``ldvrl-bench weights init`` / ``weights export-onnx``: the file's sha256 and size, the cfg it
  belongs to (path and sha256), the seed, and ``"trained": false`` for seeded weights, so that
  untrained weights are never mistaken for trained ones.
* A **directory manifest** ``manifest.json`` (``weights/manifest.json``) listing the sha256 of every
  file shipped in that directory.

Loading a model file checks both when they exist: a file whose sha256 differs from its manifest is a
``ValueError`` (edited by hand, or regenerated without updating the manifest).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from ldvrl_runtime.fileio import write_text_atomic

SIDECAR_SUFFIX = ".manifest.json"
DIR_MANIFEST_NAME = "manifest.json"
#: First bytes of a git-LFS pointer file (what a clone without ``git lfs pull`` holds).
GIT_LFS_MAGIC = b"version https://git-lfs"
#: What a git-annex pointer file or link target contains.
GIT_ANNEX_MARKER = "annex/objects/"

#: THE commands that recreate each kind of file, quoted by every "missing / stale / pointer" error.
REGENERATE_COMMANDS = {
    "cfgs": "ldvrl-bench weights cfgs --out {folder}",
    "weights": "ldvrl-bench weights init --cfg {cfg} --seed 0 --out {path} --force",
    "onnx": "ldvrl-bench weights export-onnx --cfg CFG --weights WEIGHTS --out {path} --force",
    "sample": "ldvrl-bench dataset record --out {path} --frames 96 --seed 0 --force",
}


def regenerate_command(kind: str, **fields: object) -> str:
    """The command that recreates a file of ``kind`` (a key of ``REGENERATE_COMMANDS``), filled in.

    Args:
        kind: ``"cfgs"``, ``"weights"``, ``"onnx"`` or ``"sample"``.
        fields: the placeholders of that command (``path``, ``cfg``, ``folder``).

    Returns:
        The command line.
    """
    try:
        template = REGENERATE_COMMANDS[kind]
    except KeyError:
        raise ValueError(f"no regenerate command for {kind!r}; known: {sorted(REGENERATE_COMMANDS)}") from None
    return template.format(**fields)


def check_not_pointer(path: str | os.PathLike[str], what: str, command: str) -> None:
    """Refuse a git-LFS pointer or a git-annex link/pointer in place of a real file.

    A clone without ``git lfs pull`` / ``git annex get`` holds a small text file (or a dangling link)
    where the model or data file should be; loading it would give a confusing parser error far away.

    Args:
        path: the file (it may be a dangling symlink).
        what: what the file should be, for the message (``"darknet weights"``, ``"an ONNX model"``).
        command: the command that recreates it, quoted in the message.

    Raises:
        ValueError: the file is a pointer; the message says how to fetch or regenerate it.
    """
    p = Path(path)
    if p.is_symlink() and not p.exists() and GIT_ANNEX_MARKER in os.readlink(p):
        raise ValueError(f"{p} is a git-annex link whose content is not here: run `git annex get {p}` "
                         f"or regenerate it with `{command}`")
    if not p.is_file():
        return
    with open(p, "rb") as fh:
        head = fh.read(64)
    if head.startswith(GIT_LFS_MAGIC):
        raise ValueError(f"{p} is a git-LFS pointer ({p.stat().st_size} bytes), not {what}: run `git lfs pull` "
                         f"or regenerate it with `{command}`")
    if GIT_ANNEX_MARKER.encode() in head:
        raise ValueError(f"{p} is a git-annex pointer, not {what}: run `git annex get {p}` or regenerate it "
                         f"with `{command}`")


def sha256_file(path: str | os.PathLike[str], chunk_bytes: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in chunks (weights files can be ~250 MB).

    Args:
        path: the file.
        chunk_bytes: read size.

    Returns:
        The lowercase hex digest.
    """
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(chunk_bytes):
            h.update(chunk)
    return h.hexdigest()


def sidecar_path(path: str | os.PathLike[str]) -> Path:
    """Where the sidecar manifest of ``path`` lives (``<path>.manifest.json``)."""
    p = Path(path)
    return p.with_name(p.name + SIDECAR_SUFFIX)


def read_sidecar(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The sidecar manifest of ``path`` as a dict, or None when there is none.

    Args:
        path: the model file (not the sidecar).

    Returns:
        The parsed sidecar, or None.

    Raises:
        ValueError: the sidecar exists but is not valid JSON.
    """
    sp = sidecar_path(path)
    if not sp.is_file():
        return None
    try:
        data = json.loads(sp.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{sp}: sidecar manifest is not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{sp}: sidecar manifest must be a JSON object")
    return data


def verify_model_file(path: str | os.PathLike[str], regenerate_hint: str) -> dict[str, Any]:
    """Check ``path`` against its sidecar and its directory manifest (each when present).

    Args:
        path: the model file.
        regenerate_hint: the command that recreates the file, quoted in errors.

    Returns:
        What was checked: ``{"sha256": ..., "sidecar": dict | None, "dir_manifest": bool,
        "trained": bool | None}``.

    Raises:
        ValueError: a manifest lists a different sha256 (or size) than the file has.
    """
    p = Path(path)
    digest = sha256_file(p)
    sidecar = read_sidecar(p)
    if sidecar is not None:
        want = sidecar.get("sha256")
        if want != digest:
            raise ValueError(f"{p}: sha256 {digest[:12]}... does not match its sidecar "
                             f"{sidecar_path(p).name} ({str(want)[:12]}...): the file changed after the "
                             f"manifest was written; regenerate it with `{regenerate_hint}`")
    listed = False
    dm = p.parent / DIR_MANIFEST_NAME
    if dm.is_file() and p.name != DIR_MANIFEST_NAME:
        try:
            entries = json.loads(dm.read_text(encoding="utf-8")).get("files", {})
        except (json.JSONDecodeError, UnicodeDecodeError, AttributeError) as exc:
            raise ValueError(f"{dm}: manifest is not a valid JSON object with 'files' ({exc})") from None
        entry = entries.get(p.name)
        if entry is not None:
            listed = True
            want = entry.get("sha256") if isinstance(entry, dict) else entry
            if want != digest:
                raise ValueError(f"{p}: sha256 {digest[:12]}... does not match {dm} ({str(want)[:12]}...): "
                                 f"the shipped file was edited; regenerate it with `{regenerate_hint}`")
    trained = None if sidecar is None else sidecar.get("trained")
    return {"sha256": digest, "sidecar": sidecar, "dir_manifest": listed, "trained": trained}


def update_dir_manifest(folder: str | os.PathLike[str], names: list[str]) -> Path:
    """Record the sha256 and size of ``names`` in ``folder/manifest.json``, atomically.

    Entries of other files are kept while those files exist (the cfgs and a shipped trained model can
    be written by different commands without one erasing the other); entries of vanished files go.

    Args:
        folder: the folder (``weights/``).
        names: file names inside ``folder`` to (re)hash.

    Returns:
        The manifest path.
    """
    d = Path(folder)
    path = d / DIR_MANIFEST_NAME
    old: dict[str, Any] = {}
    if path.is_file():
        try:
            old = json.loads(path.read_text(encoding="utf-8")).get("files", {})
        except (json.JSONDecodeError, AttributeError) as e:
            raise ValueError(f"{path} is not a valid manifest ({e}); delete it and regenerate") from e
    files = {n: e for n, e in old.items() if (d / n).is_file()}
    for n in names:
        p = d / n
        files[n] = {"sha256": sha256_file(p), "bytes": p.stat().st_size}
    manifest = {"format": "ldvrl-bench weights manifest v1",
                "note": "sha256 of every file shipped in this folder; checked on load. Cfgs: "
                        "`ldvrl-bench weights cfgs --out weights`; trained models: ship_model().",
                "files": dict(sorted(files.items()))}
    write_text_atomic(path, json.dumps(manifest, indent=2) + "\n")
    return path

