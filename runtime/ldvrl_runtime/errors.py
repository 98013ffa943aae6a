"""The two user-facing exception kinds, for library code that must say "usage error" or "failure".

They live here, below every command line, so that a library module (the MAVLink link, a loader) can raise
them without importing a command-line module. :mod:`ldvrl_runtime.cli_errors` maps them to exit codes
(2 and 1) and re-exports them. :class:`Interrupted` is a signal (SIGINT, SIGTERM) turned into an exit:
:func:`interruptible` raises it, a command that keeps its finished work catches it, writes, and raises it
again with a message; the process then exits 128 + the signal's number (130, 143).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["CommandFailure", "Interrupted", "UsageError", "interruptible"]


class UsageError(ValueError):
    """The user asked for something invalid (exit code 2)."""


class CommandFailure(RuntimeError):
    """The command was valid but could not do its work (exit code 1)."""


class Interrupted(SystemExit):
    """The process was asked to stop (SIGINT or SIGTERM); exits ``128 + signum`` when uncaught (130, 143).

    A SystemExit, so ``with`` blocks and ``finally`` clauses unwind (a sink's close writes its final
    Hover) and no traceback is printed.

    Attributes:
        signum: the signal's number.
        reason: "SIGINT" or "SIGTERM", what a result file records.
        message: what the command did with its finished work (one line), or None.
    """

    def __init__(self, signum: int, message: str | None = None) -> None:
        super().__init__(128 + int(signum))
        self.signum = int(signum)
        self.reason = signal.Signals(self.signum).name
        self.message = message

    def with_message(self, message: str) -> Interrupted:
        """The same interruption, saying what became of the finished work."""
        return Interrupted(self.signum, message)

    def __str__(self) -> str:
        return f"interrupted ({self.reason})" + (f": {self.message}" if self.message else "")


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted` in the main thread.

    Python's default SIGTERM kills the process without unwinding (no final zero set-point, no record of
    the finished episodes); a process started in the background may inherit SIGINT as ignored. Outside
    the main thread (where handlers cannot be installed) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _raise(signum: int, _frame: Any) -> None:
        raise Interrupted(signum)

    previous = {s: signal.signal(s, _raise) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
