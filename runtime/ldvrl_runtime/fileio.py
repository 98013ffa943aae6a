"""THE atomic file writes: every file the project writes goes through here.

A writer that is killed half-way (Ctrl-C, OOM, power) must leave either the old file or the new one,
never a truncated mix: each function writes a temporary sibling (same folder, so the rename stays on
one filesystem), fsyncs it, renames it over the target with ``os.replace`` and then fsyncs the folder
so that the rename itself survives a crash. Temporary names start with ``.`` and end ``.tmp<pid>``:
they are hidden and cannot collide between processes.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_directory", "atomic_open", "check_new_file", "check_new_folder", "fsync_dir", "json_default",
           "write_bytes_atomic", "write_json_atomic", "write_text_atomic"]


def _tmp_sibling(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


def fsync_dir(folder: str | os.PathLike[str]) -> None:
    """fsync a directory so that renames inside it are durable (a no-op where the OS refuses)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows cannot open directories
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some filesystems do not support it
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "wb", **open_kwargs: Any) -> Iterator[IO[Any]]:
    """Open a temporary sibling of ``path`` for writing; on a clean exit it replaces ``path``.

    On an exception the temporary file is removed and ``path`` is left as it was. Parent folders are
    created. ``mode`` must be a write mode ("w", "wb", "w" + newline="" for csv ...).
    """
    if "w" not in mode:
        raise ValueError(f"atomic_open needs a write mode ('w' or 'wb'), got {mode!r}")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_sibling(p)
    try:
        with open(tmp, mode, **open_kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(p.parent)


def check_new_file(path: str | os.PathLike[str], *, force: bool, option: str = "--out") -> Path:
    """``path`` as a Path, after making sure that writing it replaces no user's file by accident.

    Call it before the work, so that a refusal costs nothing. ``option`` names the command-line option
    in the message.

    Raises:
        ValueError: ``path`` is an existing folder, or an existing file and ``force`` is False.
    """
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option} {p} is a folder; name a file")
    if p.exists() and not force:
        raise ValueError(f"{option} {p} exists; pass --force to replace it")
    return p


def check_new_folder(path: str | os.PathLike[str], *, force: bool, option: str = "--out") -> Path:
    """``path`` as a Path, after making sure that filling it replaces no user's files by accident.

    A missing or empty folder is fine; a folder that already holds files needs ``force`` (the command then
    replaces the files it writes, nothing else). Call it before the work.

    Raises:
        ValueError: ``path`` is an existing file, or a non-empty folder and ``force`` is False.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option} {p} is a file; name a folder")
    if p.is_dir() and any(p.iterdir()) and not force:
        raise ValueError(f"{option} {p} already holds files; pass --force to write into it")
    return p


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return Path(path)


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON (numpy scalars/arrays and paths allowed) to ``path`` atomically."""
    return write_text_atomic(path, json.dumps(obj, indent=2, default=json_default) + "\n")


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Fill a temporary sibling directory; on a clean exit it takes the place of ``path``.

    For multi-file artefacts (checkpoints): readers see the old directory or the complete new one.
    An existing ``path`` is moved aside first and deleted only after the new one is in place, so a
    kill between the two renames leaves the old directory under a hidden ``.NAME.old<pid>`` name,
    never nothing. On an exception the temporary directory is removed.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_sibling(p)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
        for f in tmp.iterdir():
            if f.is_file():
                with open(f, "rb") as fh:
                    os.fsync(fh.fileno())
        fsync_dir(tmp)
        old = p.with_name(f".{p.name}.old{os.getpid()}")
        if p.exists():
            os.replace(p, old)
        os.replace(tmp, p)
        fsync_dir(p.parent)
        if old.exists():
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def json_default(o: Any) -> Any:
    """``json.dumps(default=...)`` for numpy scalars and arrays and for paths."""
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
