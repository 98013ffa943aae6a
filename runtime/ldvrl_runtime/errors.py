"""The two user-facing exception kinds, for library code that must say "usage error" or "failure".

They live here, below every command line, so that a library module (the MAVLink link, a loader) can raise
them without importing a command-line module. :mod:`ldvrl_runtime.cli_errors` maps them to exit codes
(2 and 1) and re-exports them.
"""

from __future__ import annotations

__all__ = ["CommandFailure", "UsageError"]


class UsageError(ValueError):
    """The user asked for something invalid (exit code 2)."""


class CommandFailure(RuntimeError):
    """The command was valid but could not do its work (exit code 1)."""
