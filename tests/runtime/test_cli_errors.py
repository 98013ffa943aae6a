"""THE CLI error style: one line and exit 2 for a user error, 1 for a failure, a traceback for a bug."""

import errno
import signal
from typing import Literal

import pytest
import typer
from typer.testing import CliRunner

from ldvrl_runtime.cli_errors import (
    CommandFailure,
    OneLineErrorsCommand,
    OneLineErrorsGroup,
    UsageError,
    exit_code_for,
)
from ldvrl_runtime.errors import Interrupted

runner = CliRunner()


class Bug(Exception):
    pass


def _app() -> typer.Typer:
    app = typer.Typer(cls=OneLineErrorsGroup, add_completion=False, no_args_is_help=True,
                      pretty_exceptions_enable=False)

    @app.command()
    def count(n: int = typer.Option(1, min=1, help="How many.")) -> None:
        """Count to n."""
        typer.echo(f"counted {n}")

    @app.command()
    def pick(colour: Literal["red", "blue"] = "red") -> None:
        """Pick a colour."""

    @app.command()
    def fail(kind: str = typer.Option(...)) -> None:
        """Raise the exception named by --kind."""
        if kind == "value":
            raise ValueError("--size must be one of [1, 2],\n  got 7")
        if kind == "usage":
            raise UsageError("run 'x' not found")
        if kind == "runtime":
            raise RuntimeError("training diverged at step 3")
        if kind == "failure":
            raise CommandFailure("export failed: onnx check")
        if kind == "os":
            raise OSError(errno.EACCES, "Permission denied", "/data/ckpt")
        if kind == "full":
            raise OSError(errno.ENOSPC, "No space left on device", "/data/ckpt")
        if kind == "torch-full":  # torch.save's zip writer on a full disk
            raise RuntimeError("[enforce fail at inline_container.cc:595] . unexpected pos 64 vs 0: file write failed")
        if kind == "sigterm":
            raise Interrupted(signal.SIGTERM, "wrote 3 finished episodes to r.json (interrupted: true)")
        if kind == "empty":
            raise ValueError()
        if kind == "interrupt":
            raise KeyboardInterrupt
        raise Bug("an honest bug")

    return app


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


def test_success_exits_zero():
    res = runner.invoke(_app(), ["count", "--n", "3"])
    assert res.exit_code == 0 and res.output == "counted 3\n"


def test_value_error_is_one_line_and_exit_2():
    res = runner.invoke(_app(), ["fail", "--kind", "value"])
    assert res.exit_code == 2
    assert _lines(res.output) == ["error: --size must be one of [1, 2], got 7"]  # whitespace folded to one line
    assert "Traceback" not in res.output


def test_usage_error_is_exit_2():
    res = runner.invoke(_app(), ["fail", "--kind", "usage"])
    assert res.exit_code == 2
    assert _lines(res.output) == ["error: run 'x' not found"]


@pytest.mark.parametrize(("kind", "line"), [
    ("runtime", "error: training diverged at step 3"),
    ("failure", "error: export failed: onnx check"),
    ("os", "error: [Errno 13] Permission denied: '/data/ckpt'"),
])
def test_failures_are_one_line_and_exit_1(kind, line):
    res = runner.invoke(_app(), ["fail", "--kind", kind])
    assert res.exit_code == 1
    assert _lines(res.output) == [line]


def test_an_empty_message_still_says_what_failed():
    res = runner.invoke(_app(), ["fail", "--kind", "empty"])
    assert res.exit_code == 2
    assert _lines(res.output) == ["error: ValueError"]


def test_interrupt_exits_130_without_a_traceback():
    res = runner.invoke(_app(), ["fail", "--kind", "interrupt"])
    assert res.exit_code == 130
    assert "Traceback" not in res.output and "error:" not in res.output


@pytest.mark.parametrize("kind", ["full", "torch-full"])
def test_a_full_disk_is_one_line_saying_so_and_exit_2(kind):
    res = runner.invoke(_app(), ["fail", "--kind", kind])
    assert res.exit_code == 2
    where = "/data/ckpt" if kind == "full" else "a file"
    assert _lines(res.output) == [f"error: disk full writing {where}: free some space and run it again"]


def test_a_signal_exits_128_plus_its_number_with_what_became_of_the_work():
    res = runner.invoke(_app(), ["fail", "--kind", "sigterm"])
    assert res.exit_code == 143
    assert _lines(res.output) == ["interrupted (SIGTERM): wrote 3 finished episodes to r.json (interrupted: true)"]


def test_option_parser_errors_are_one_line_and_exit_2():
    app = _app()
    res = runner.invoke(app, ["count", "--n", "0"])
    assert res.exit_code == 2
    assert _lines(res.output) == ["error: Invalid value for '--n': Input should be greater than or equal to 1, "
                                  "got '0' (see 'root count --help')"]  # the value the user gave is named
    res = runner.invoke(app, ["count", "--n", "many"])
    assert res.exit_code == 2
    assert _lines(res.output) == ["error: Invalid value for '--n': Input should be a valid integer, unable to "
                                  "parse string as an integer, got 'many' (see 'root count --help')"]
    res = runner.invoke(app, ["pick", "--colour", "green"])
    assert res.exit_code == 2
    assert _lines(res.output) == ["error: Invalid value for '--colour': 'green' is not one of 'red', 'blue'. "
                                  "(see 'root pick --help')"]  # without pydantic's "Value error," noise
    res = runner.invoke(app, ["count", "--bogus"])
    assert res.exit_code == 2
    assert _lines(res.output) == ["error: No such option: --bogus (see 'root count --help')"]
    res = runner.invoke(app, ["nosuch"])
    assert res.exit_code == 2
    assert _lines(res.output) == ["error: No such command 'nosuch'. (see 'root --help')"]


def test_programming_error_keeps_its_traceback():
    res = runner.invoke(_app(), ["fail", "--kind", "bug"])
    assert isinstance(res.exception, Bug)  # re-raised, not swallowed into a one-liner
    assert res.exit_code == 1
    assert "error:" not in res.output


def test_help_exits_zero():
    app = _app()
    res = runner.invoke(app, ["--help"])
    assert res.exit_code == 0 and "count" in res.output and "fail" in res.output
    res = runner.invoke(app, ["count", "--help"])
    assert res.exit_code == 0 and "How many." in res.output


def test_bare_group_shows_help_and_exits_2():
    res = runner.invoke(_app(), [])
    assert res.exit_code == 2 and "count" in res.output


def test_single_command_class():
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)

    @app.command(cls=OneLineErrorsCommand)
    def only(x: int = 0) -> None:
        raise ValueError(f"x={x} is not valid")

    res = runner.invoke(app, ["--x", "4"])
    assert res.exit_code == 2 and _lines(res.output) == ["error: x=4 is not valid"]


@pytest.mark.parametrize(("exc", "code"), [
    (ValueError("v"), 2), (UsageError("u"), 2), (RuntimeError("r"), 1), (CommandFailure("c"), 1),
    (FileNotFoundError("f"), 1), (PermissionError("p"), 1), (KeyError("k"), None), (TypeError("t"), None),
])
def test_exit_code_for(exc, code):
    assert exit_code_for(exc) == code
