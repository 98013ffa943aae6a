"""THE atomic file writes: every file the project writes goes through here.

A writer that is killed half-way (Ctrl-C, OOM, power) must leave either the old file or the new one,
never a truncated mix: each function writes a temporary sibling (same folder, so the rename stays on
one filesystem), fsyncs it, renames it over the target with ``os.replace`` and then fsyncs the folder
so that the rename itself survives a crash. Temporary names start with ``.`` and end ``.tmp<pid>``:
they are hidden and cannot collide between processes.

THE output rule of every command (:func:`check_outputs`, with :func:`check_new_file` and
:func:`check_new_folder` for one output): an existing file or a folder holding files is refused unless
``--force``; with ``--force`` the command replaces only the files it writes itself (a folder's other
files are kept); two outputs that resolve to the same path are refused; the folder each output goes to
must be writable, checked before the work starts. :func:`output_lock` is the advisory lock a writer
holds for its whole run, so a second writer of the same output is refused naming the holder's PID.
A full disk is reported as such: :func:`disk_full_message`.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any, Literal

try:  # POSIX; elsewhere the lock is a no-op
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None  # type: ignore[assignment]

from ldvrl_runtime.errors import UsageError

__all__ = ["OutputBusy", "atomic_directory", "atomic_open", "check_new_file", "check_new_folder", "check_outputs",
           "disk_full_message", "fsync_dir", "is_disk_full", "json_default", "lock_path", "output_lock",
           "remove_stale_temps", "write_bytes_atomic", "write_json_atomic", "write_text_atomic"]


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


def _check_writable(p: Path, option: str) -> None:
    """The nearest existing folder at or above where ``p`` goes must be a writable folder."""
    folder = p.parent if not p.is_dir() else p
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise UsageError(f"{option} {p}: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {p}: cannot write in {folder} (permission denied); choose a writable place")


def check_outputs(outputs: Sequence[tuple[str, str | os.PathLike[str] | None, Literal["file", "folder"]]], *,
                  force: bool) -> list[Path | None]:
    """THE output rule (module docstring), for every output of one command at once; call it before the work.

    Args:
        outputs: (option name, path or None for an output not asked for, "file" or "folder").
        force: the command's ``--force``: an existing file is replaced, a folder that holds files is
            written into (the command replaces only its own files there).

    Returns:
        The paths as Paths (None where none was given), in order.

    Raises:
        UsageError (a ValueError): a file output is a folder or exists (without ``force``); a folder
            output is a file or holds files (without ``force``); two outputs resolve to the same path,
            or one lies inside a folder output; the folder it goes to is not writable.
    """
    seen: list[tuple[str, Path, str]] = []
    out: list[Path | None] = []
    for option, path, kind in outputs:
        if path is None:
            out.append(None)
            continue
        p = Path(path)
        if kind == "file":
            if p.is_dir():
                raise UsageError(f"{option} {p} is a folder; name a file")
            if p.exists() and not force:
                raise UsageError(f"{option} {p} exists; pass --force to replace it")
        elif kind == "folder":
            if p.exists() and not p.is_dir():
                raise UsageError(f"{option} {p} is a file; name a folder")
            if p.is_dir() and any(p.iterdir()) and not force:
                raise UsageError(f"{option} {p} already holds files; pass --force to write into it")
        else:  # pragma: no cover - a programming error
            raise TypeError(f"output kind must be 'file' or 'folder', got {kind!r}")
        real = Path(os.path.realpath(p))
        for other_option, other, other_kind in seen:
            if real == other:
                raise UsageError(f"{option} {p} and {other_option} are the same path: name two different ones")
            if (kind == "file" and other_kind == "folder" and other in real.parents) or (
                    kind == "folder" and other_kind == "file" and real in other.parents):
                raise UsageError(f"{option} {p} and {other_option} overlap (one is inside the other's folder): "
                                 f"name separate places")
        _check_writable(p, option)
        seen.append((option, real, kind))
        out.append(p)
    return out


def check_new_file(path: str | os.PathLike[str], *, force: bool, option: str = "--out") -> Path:
    """``path`` as a Path, after making sure that writing it replaces no user's file by accident.

    :func:`check_outputs` for one file: call it before the work, so that a refusal costs nothing.
    ``option`` names the command-line option in the message.

    Raises:
        UsageError (a ValueError): ``path`` is an existing folder, or an existing file and ``force`` is
            False, or its folder cannot be written.
    """
    p = check_outputs([(option, path, "file")], force=force)[0]
    assert p is not None
    return p


def check_new_folder(path: str | os.PathLike[str], *, force: bool, option: str = "--out") -> Path:
    """``path`` as a Path, after making sure that filling it replaces no user's files by accident.

    :func:`check_outputs` for one folder: a missing or empty folder is fine; a folder that already holds
    files needs ``force`` (the command then replaces the files it writes, nothing else). Call it before
    the work.

    Raises:
        UsageError (a ValueError): ``path`` is an existing file, or a non-empty folder and ``force`` is
            False, or it cannot be written.
    """
    p = check_outputs([(option, path, "folder")], force=force)[0]
    assert p is not None
    return p


class OutputBusy(UsageError):
    """Another process holds the output's lock (:func:`output_lock`)."""


def lock_path(path: str | os.PathLike[str]) -> Path:
    """The lock file of an output: a hidden sibling ``.NAME.lock`` (never inside a folder output)."""
    p = Path(os.path.realpath(path))
    return p.with_name(f".{p.name}.lock")


def _holder(fd: int) -> str:
    with contextlib.suppress(OSError, ValueError):
        text = os.pread(fd, 64, 0).decode("ascii", "replace").strip()
        if text:
            return text
    return "unknown"


@contextlib.contextmanager
def output_lock(path: str | os.PathLike[str], option: str = "--out") -> Iterator[Path]:
    """Hold an advisory lock on the output ``path`` (a file or a run folder) for the block's life.

    The lock is ``fcntl.flock`` on :func:`lock_path`, which holds the holder's PID; the kernel drops it
    when the process dies (even on SIGKILL), so a crash never leaves a stale lock. The lock file is
    removed on release.

    Raises:
        OutputBusy (a UsageError): another process holds it; the message names its PID.
    """
    lp = lock_path(path)
    if fcntl is None:  # pragma: no cover
        yield lp
        return
    lp.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(lp, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise OutputBusy(f"{option} {path} is in use by another process (PID {holder}, lock {lp}): "
                             f"wait for it to finish or choose another {option}") from None
        # the holder before us may have removed the file between our open and our lock: lock the file in place
        try:
            same = os.fstat(fd).st_ino == os.stat(lp).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield lp
    finally:
        with contextlib.suppress(OSError):
            lp.unlink()
        os.close(fd)


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` (an OSError, or a library's RuntimeError wrapping one) says the disk is full."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(exc)
    return any(m in text for m in ("No space left on device", "Disk quota exceeded", "database or disk is full")) or (
        isinstance(exc, RuntimeError) and "inline_container" in text and "write" in text.lower())


def disk_full_message(where: str | os.PathLike[str], rerun: str = "free some space and run it again") -> str:
    """THE one line of a full disk: where, and how to go on."""
    return f"disk full writing {where}: {rerun}"


def remove_stale_temps(folder: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary siblings (``.NAME.tmpPID``, ``.NAME.oldPID``) a killed writer left in ``folder``.

    Only names this module makes are touched, and only those of processes that are no longer running.
    Returns what was removed.
    """
    removed: list[Path] = []
    f = Path(folder)
    if not f.is_dir():
        return removed
    for p in f.iterdir():
        name = p.name
        if not name.startswith("."):
            continue
        for marker in (".tmp", ".old"):
            head, sep, pid = name.rpartition(marker)
            if sep and head and pid.isdigit():
                if int(pid) != os.getpid() and _pid_alive(int(pid)):
                    break
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    with contextlib.suppress(OSError):
                        p.unlink()
                removed.append(p)
                break
    return removed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover - someone else's process
        return True
    return True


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
