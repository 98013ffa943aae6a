"""Options several commands share, spelled and applied in one place (``--threads``), ``plural`` and
``named_files``.

The thread policy: every command that runs torch or ONNX Runtime takes ``--threads`` (default 1 intra-op
thread per process, as ``train`` does) and applies it before its first tensor op. One thread per process is
what holds up on shared cores (a companion computer running a flight stack, a CI runner, another job): there
torch's default (one thread per core) makes the threads of one process wait on each other, 342 s instead of
57 s for the README's evaluation on a loaded 2-core VM, while on an idle machine the two are close.
Parallel work runs processes side by side (studies' trials), not threads.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
from collections.abc import Iterator
from typing import Any

import typer

from ldvrl_runtime.configs import check_threads
from ldvrl_runtime.errors import UsageError

THREADS_HELP = ("Intra-op threads of torch and ONNX Runtime in this process (default 1: robust on shared "
                "cores; more helps only on an idle machine).")


def threads_option(help_text: str = THREADS_HELP) -> Any:
    """The ``--threads`` option (default 1), for a command's signature."""
    return typer.Option(1, "--threads", min=1, help=help_text)


def use_threads(n: int) -> int:
    """Check ``n`` (at most 4 per usable CPU) and make it this process's intra-op thread count: torch's (when
    installed) now, before any tensor op, and OpenMP's for what starts later (child processes, a torch
    imported afterwards). Returns ``n`` for the command's record and its ONNX Runtime sessions."""
    n = check_threads(n, "--threads")
    os.environ["OMP_NUM_THREADS"] = str(n)
    if importlib.util.find_spec("torch") is not None:
        from ldvrl_bench.agents.common import set_torch_threads

        set_torch_threads(n)
    return n


def plural(n: int, word: str, many: str | None = None) -> str:
    """``n`` and ``word`` in the number it takes: "1 cell", "4 cells", "1 episode", "2 batches" (``many``)."""
    return f"{n:,} {word if n == 1 else (many or word + 's')}"


@contextlib.contextmanager
def named_files() -> Iterator[None]:
    """A missing file the user named is a usage error (exit 2), not a failure of the command."""
    try:
        yield
    except FileNotFoundError as exc:
        raise UsageError(str(exc)) from None
