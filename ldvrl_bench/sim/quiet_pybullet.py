"""pybullet, imported without the ``pybullet build time: ...`` line its C extension prints at import.

That banner went out on every simulator command, ahead of a command's own output and error lines. It is
written by C code (on stderr with pybullet 3.2), so it is silenced at the file descriptors: stdout and
stderr (fds 1 and 2) point at ``/dev/null`` for the import, C's buffers are flushed there, then both are
restored. Import ``pybullet`` from here (``from ldvrl_bench.sim.quiet_pybullet import pybullet as p``).
"""

from __future__ import annotations

import ctypes
import os
import sys
from types import ModuleType


def import_pybullet() -> ModuleType:
    """``import pybullet`` with fds 1 and 2 silenced (a plain import where they cannot be duplicated)."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = {fd: os.dup(fd) for fd in (1, 2)}
    except (OSError, ValueError, AttributeError):  # no usable fds (a closed or replaced stdout / stderr)
        import pybullet

        return pybullet
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in saved:
            os.dup2(devnull, fd)
        import pybullet

        try:
            ctypes.CDLL(None).fflush(None)  # the banner sits in C's stdout buffer when stdout is no terminal
        except (OSError, AttributeError):  # pragma: no cover - no C library handle (not Linux/macOS)
            pass
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)
    return pybullet


pybullet = import_pybullet()
