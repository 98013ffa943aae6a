"""THE progress display of a long job (evaluation episodes, suite cells, dataset frames, detector batches).

On a terminal, a bar (Rich, redrawn in place); anywhere else (a log file, CI, a pipe), plain lines: one at
most every ``every_s`` seconds while work advances, one for each finished unit the job reports with
:meth:`JobProgress.note`, and one at the end, so that a long job is never silent for more than ~10 s and
never floods a log with carriage returns. The interface is tqdm's subset the jobs use (``update``,
``set_postfix``, ``close``), so a job does not care which of the two it got.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import IO, Any

__all__ = ["HEARTBEAT_S", "JobProgress"]

#: The longest a job stays silent off a terminal while it advances.
HEARTBEAT_S = 10.0


class JobProgress:
    """Progress of ``total`` units of ``unit`` (e.g. 6000 "frame") under the label ``desc``.

    Args:
        stream: where it goes (default stderr).
        tty: draw a bar (default: whether ``stream`` is a terminal).
        every_s: the longest gap between two lines off a terminal.
        clock: seconds, monotonic (a test passes a fake one).
        initial: units already done (a resumed job).
    """

    def __init__(self, desc: str, total: int, unit: str, *, stream: IO[str] | None = None, tty: bool | None = None,
                 every_s: float = HEARTBEAT_S, clock: Callable[[], float] = time.monotonic, initial: int = 0) -> None:
        self.desc, self.total, self.unit, self.n = desc, int(total), unit, int(initial)
        self.stream = sys.stderr if stream is None else stream
        self.every_s, self.clock = every_s, clock
        self.t0 = self.last = clock()
        self.postfix = ""
        self.closed = False
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty()) if tty is None and callable(isatty) else bool(tty)
        self._bar: Any = None
        if self.tty:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._bar = Progress(TextColumn(desc), BarColumn(), MofNCompleteColumn(), TextColumn(unit),
                                 TimeElapsedColumn(), TextColumn("{task.fields[post]}"),
                                 console=Console(file=self.stream), transient=False)
            self._task = self._bar.add_task(desc, total=self.total, completed=self.n, post="")
            self._bar.start()

    def _line(self, text: str) -> None:
        print(text, file=self.stream, flush=True)
        self.last = self.clock()

    def _status(self) -> str:
        pct = f" ({100 * self.n / self.total:.0f}%)" if self.total > 0 else ""
        post = f", {self.postfix}" if self.postfix else ""
        return f"{self.desc}: {self.n:,}/{self.total:,} {self.unit}{pct}, {self.clock() - self.t0:.0f} s{post}"

    def update(self, n: int = 1) -> None:
        """``n`` more units done."""
        self.n += n
        if self._bar is not None:
            self._bar.update(self._task, completed=self.n)
        elif self.clock() - self.last >= self.every_s:
            self._line(self._status())

    def set_postfix(self, **fields: Any) -> None:
        """Figures shown beside the count (e.g. epoch, loss)."""
        self.postfix = ", ".join(f"{k} {v}" for k, v in fields.items())
        if self._bar is not None:
            self._bar.update(self._task, post=self.postfix)

    def note(self, text: str) -> None:
        """A finished unit's own line (a suite cell's result): above the bar, or as a plain line."""
        if self._bar is not None:
            self._bar.console.print(text, highlight=False, markup=False)
        else:
            self._line(text)

    def close(self) -> None:
        """Finish: the bar's last state, or the closing line."""
        if self.closed:
            return
        self.closed = True
        if self._bar is not None:
            self._bar.stop()
        else:
            self._line(self._status() + " - done" if self.n >= self.total else self._status())

    def __enter__(self) -> JobProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
