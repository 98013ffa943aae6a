"""THE error style of both command lines (``ldvrl-bench`` and ``ldvrl-run``).

A user error is one line on stderr, ``error: <what was wrong, and what would be valid>``, never a
traceback:

* exit code 2, usage errors: a bad option value or file the user named. Raised as
  :class:`UsageError` or as any ``ValueError`` (the project's configs, parsers and loaders raise
  ValueError naming the bad value), or by the option parser itself (unknown option, ``min=``...).
* exit code 1, failures: the work itself failed (:class:`CommandFailure`, ``OSError`` such as a full
  disk or a permission error, ``RuntimeError``).
* 130 / 143: interrupted (SIGINT / SIGTERM, :class:`~ldvrl_runtime.errors.Interrupted`): one line saying what
  became of the finished work. A programming error (anything else) still shows its traceback: that is a
  bug to report, not a user error.

Commands raise; the root Typer app is built with ``cls=OneLineErrorsGroup`` (or a single command
with ``cls=OneLineErrorsCommand``) and turns the exception into the line and the exit code. Because
this lives in the group's ``main``, ``typer.testing.CliRunner`` sees exactly what a user sees.
"""

from __future__ import annotations

import importlib.util
import shutil
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import typer
from typer import _click
from typer.core import TyperCommand, TyperGroup

from ldvrl_runtime.errors import CommandFailure, Interrupted, UsageError
from ldvrl_runtime.fileio import disk_full_message, is_disk_full

if TYPE_CHECKING:
    from typer._click.exceptions import UsageError as ClickUsageError

__all__ = ["EXTRA_OF_MODULE", "CommandFailure", "OneLineErrorsCommand", "OneLineErrorsGroup", "UsageError",
           "exit_code_for", "missing_extra_message"]

USAGE_EXIT = 2
FAILURE_EXIT = 1
INTERRUPT_EXIT = 130


#: The extra that installs each optional top-level module a command may import (pyproject.toml's
#: ``[project.optional-dependencies]``); the base install is the runtime's alone (numpy, OpenCV, ONNX Runtime).
EXTRA_OF_MODULE = {
    "torch": "train", "onnx": "train", "tensorboard": "train", "tqdm": "train", "pycocotools": "train",
    "pybullet": "sim", "pybullet_data": "sim", "gymnasium": "sim", "PIL": "sim", "matplotlib": "sim",
    "rosbags": "ros", "pymavlink": "mavlink", "serial": "mavlink", "zmq": "zmq", "ray": "ray", "mavsdk": "mavsdk",
    "mcap": "foxglove",
    "ultralytics": "ultralytics", "torchvision": "ultralytics", "hypothesis": "dev", "pytest": "dev",
}


def missing_extra_message(exc: ModuleNotFoundError) -> str | None:
    """The one line for an optional module that is not installed (naming the extra), else None.

    A command imports its heavy dependencies inside the function that needs them, so a base install runs
    every ``--help`` and fails only the command that needs, say, torch: with this line rather than a traceback.
    """
    top = (exc.name or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(top)
    if extra is None:
        return None
    # Most toolkit commands need both the simulator and torch: name both when both are missing, so that one
    # install fixes the command rather than a second error after the first.
    other = {"sim": ("train", "torch"), "train": ("sim", "gymnasium")}.get(extra)
    if other is not None and importlib.util.find_spec(other[1]) is None:
        extra = ",".join(sorted((extra, other[0])))
    return f"this command needs {top}, which is not installed: pip install 'ldvrl-bench[{extra}]'"


def exit_code_for(exc: BaseException) -> int | None:
    """The exit code for a user-facing exception; None for a programming error (re-raised)."""
    if isinstance(exc, (UsageError, ValueError)):
        return USAGE_EXIT
    if isinstance(exc, (CommandFailure, OSError, RuntimeError)):
        return FAILURE_EXIT
    return None


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _parser_message(e: ClickUsageError) -> str:
    """A parser error's message, naming the value the user gave.

    Typer checks option values (``min=``, ``max=``, types) with pydantic, whose messages ("Input should be
    greater than or equal to 1") leave out the value itself; it is on the ValidationError behind it.
    """
    msg = _one_line(e.format_message()).replace(": Value error, ", ": ")
    errors = getattr(e.__cause__, "errors", None)
    if callable(errors):
        try:
            given = errors()[0].get("input")
        except (IndexError, AttributeError, TypeError):  # pragma: no cover - another validator's shape
            given = None
        if isinstance(given, str) and repr(given) not in msg:
            msg += f", got {given!r}"
    return msg


#: Below this many terminal columns ``--help`` is click's plain layout: Rich's option table (Typer's panels)
#: then cuts long option names and defaults with an ellipsis (``--frame-timeout…`` for two different options).
RICH_HELP_MIN_COLUMNS = 110


def plain_help_when_narrow(command: Any, columns: int | None = None) -> bool:
    """Give ``command`` and every command under it click's plain help layout (wrapped, never truncated) when the
    terminal is narrower than :data:`RICH_HELP_MIN_COLUMNS`; True when it did."""
    if columns is None:
        columns = shutil.get_terminal_size().columns
    if columns >= RICH_HELP_MIN_COLUMNS:
        return False
    todo = [command]
    while todo:
        cmd = todo.pop()
        if hasattr(cmd, "rich_markup_mode"):
            cmd.rich_markup_mode = None
        todo.extend(getattr(cmd, "commands", {}).values())
    return True


class _OneLineErrors:
    """Mixin: run the click command non-standalone and print errors as one line."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True, windows_expand_args: bool = True,
             **extra: Any) -> Any:
        plain_help_when_narrow(self)
        try:
            rv = super().main(args=args, prog_name=prog_name, complete_var=complete_var,  # type: ignore[misc]
                              standalone_mode=False, windows_expand_args=windows_expand_args, **extra)
        except _click.exceptions.NoArgsIsHelpError as e:  # a bare group: Rich has printed its help, plain has not
            if e.format_message().strip():
                typer.echo(e.format_message())
            sys.exit(USAGE_EXIT)
        except _click.exceptions.UsageError as e:
            hint = ""
            if e.ctx is not None:
                hint = f" (see '{e.ctx.command_path} --help')"
            typer.echo(f"error: {_parser_message(e)}{hint}", err=True)
            sys.exit(USAGE_EXIT)
        except _click.exceptions.ClickException as e:
            typer.echo(f"error: {_one_line(e.format_message())}", err=True)
            sys.exit(e.exit_code)
        except typer.Abort:
            typer.echo("aborted", err=True)
            sys.exit(INTERRUPT_EXIT)
        except Interrupted as e:
            typer.echo(_one_line(str(e)), err=True)
            sys.exit(e.code)
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            sys.exit(INTERRUPT_EXIT)
        except ModuleNotFoundError as e:
            missing = missing_extra_message(e)
            if missing is None:
                raise
            typer.echo(f"error: {missing}", err=True)
            sys.exit(USAGE_EXIT)
        except Exception as e:
            if is_disk_full(e):
                where = getattr(e, "filename", None) or "a file"
                typer.echo(f"error: {disk_full_message(where)}", err=True)
                sys.exit(USAGE_EXIT)
            code = exit_code_for(e)
            if code is None:
                raise
            typer.echo(f"error: {_one_line(str(e)) or type(e).__name__}", err=True)
            sys.exit(code)
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)


class OneLineErrorsGroup(_OneLineErrors, TyperGroup):
    """Root group class for a multi-command Typer app (``typer.Typer(cls=OneLineErrorsGroup)``)."""


class OneLineErrorsCommand(_OneLineErrors, TyperCommand):
    """Command class for a single-command Typer app (``app.command(cls=OneLineErrorsCommand)``)."""
