"""Every command of both command lines, given one bad value, answers in THE error style.

The commands are enumerated from the Typer apps themselves, so a new command is walked automatically:
until it has a bad-value case in ``BAD_VALUES`` the walk fails and says so. Each case must exit 2
with exactly one non-empty line, starting ``error:`` and naming the bad value, and no traceback.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import typer
import typer.main
from typer.testing import CliRunner

from ldvrl_bench.cli import app as bench_app
from ldvrl_runtime.cli import app as run_app

runner = CliRunner()

MISSING = "no-such-file-7f3a"  # a name that exists nowhere: relative to the test's tmp_path
EXISTING = "users-own-file.txt"  # a file the test makes first: a command must neither accept nor replace it


def _walk(cmd: object, path: tuple[str, ...]) -> Iterator[tuple[str, ...]]:
    subs = getattr(cmd, "commands", None)
    if subs:
        for name, sub in sorted(subs.items()):
            if not getattr(sub, "hidden", False):
                yield from _walk(sub, (*path, name))
    else:
        yield path


def commands(prog: str, app: typer.Typer) -> list[str]:
    """``prog sub cmd`` for every leaf command of ``app``."""
    return [" ".join((prog, *p)) for p in _walk(typer.main.get_command(app), ())]


# command -> (arguments with one bad value, the text the error line must contain). Paths are made
# under the test's tmp_path (the test chdirs there): MISSING never exists, EXISTING is a user's file,
# "out" does not exist yet.
Case = tuple[list[str], str]
BAD_VALUES: dict[str, Case] = {
    "ldvrl-bench ablation plan": (["--seeds", "5-1"], "5-1"),
    "ldvrl-bench ablation report": ([MISSING], MISSING),
    "ldvrl-bench ablation run": (["--out", EXISTING], EXISTING),  # a file where the ablation's folder goes
    "ldvrl-bench bench env": (["--steps", "0"], "'0'"),
    "ldvrl-bench bench mavlink": (["--mavlink-rate", "60"], "60"),
    "ldvrl-bench bench pipeline": (["--pipelines", "bogus"], "bogus"),
    "ldvrl-bench bench quantize": (["--model", f"{MISSING}.onnx"], f"{MISSING}.onnx"),
    "ldvrl-bench bench replay": (["--input", "thermal"], "thermal"),
    "ldvrl-bench bench update": (["--what", "everything"], "everything"),
    "ldvrl-bench reproduce": (["--out", "out/r", "--budget", "huge"], "huge"),
    "ldvrl-bench study list": (["--jsn"], "--jsn"),  # it takes no values: a mistyped option then
    "ldvrl-bench study report": ([MISSING], MISSING),
    "ldvrl-bench study run": ([f"{MISSING}.toml"], f"{MISSING}.toml"),
    "ldvrl-bench study status": ([MISSING], MISSING),
    "ldvrl-bench suite choose": (["--record", f"{MISSING}.json"], f"{MISSING}.json"),
    "ldvrl-bench suite pool": (["--record", f"{MISSING}.json", "--setting", "A=r0,r1", "--out", "out"],
                               f"{MISSING}.json"),
    "ldvrl-bench dataset bag": (["--depth-encoding", "8UC1", "--out", "out/b.mcap"], "8UC1"),
    "ldvrl-bench sim serve": (["--camera", "udp://127.0.0.1:5570"], "udp://127.0.0.1:5570"),
    "ldvrl-bench sim compare": (["--seeds", "x", "--out", "out"], "x"),
    "ldvrl-bench dataset detect": (["--input", "thermal", "--out", "out/ds"], "thermal"),
    "ldvrl-bench dataset episodes": (["--model", f"{MISSING}.pt", "--out", "out/rec.npz"], f"{MISSING}.pt"),
    "ldvrl-bench dataset info": ([f"{MISSING}.npz"], f"{MISSING}.npz"),
    "ldvrl-bench dataset mcap-info": ([f"{MISSING}.mcap"], f"{MISSING}.mcap"),
    "ldvrl-bench dataset record": (["--policy", "psychic", "--out", "out/s.npz"], "psychic"),
    "ldvrl-bench detector darknet": (["--onnx", f"{MISSING}.onnx"], f"{MISSING}.onnx"),
    "ldvrl-bench bench detect": (["--method", "yolov9"], "yolov9"),
    "ldvrl-bench env map": (["--world-seed", "-1"], "'-1'"),
    "ldvrl-bench env rollout": (["--policy", "psychic"], "psychic"),
    "ldvrl-bench detector eval": (["--weights", f"{MISSING}.onnx", "--data", "out"], f"{MISSING}.onnx"),
    "ldvrl-bench evaluate": (["--run", MISSING], MISSING),
    "ldvrl-bench export": (["--run", f"{MISSING}.pt", "--out", "out/m.onnx"], f"{MISSING}.pt"),
    "ldvrl-bench models": (["--encoder", "gru"], "gru"),
    "ldvrl-bench plot": ([MISSING, "--out", "out/figs"], MISSING),
    "ldvrl-bench detector ship": (["--run", MISSING, "--name", "x"], MISSING),
    "ldvrl-bench agent ship": (["--run", MISSING], MISSING),
    "ldvrl-bench train": (["--out", "out/run", "--algo", "ppo"], "ppo"),
    "ldvrl-bench detector train": (["--data", MISSING, "--out", "out/run"], MISSING),
    "ldvrl-bench agent average": ([f"{MISSING}.pt", f"{MISSING}2.pt", "--out", "out/avg.pt"], f"{MISSING}.pt"),
    "ldvrl-bench agent ensemble": ([f"{MISSING}.pt", f"{MISSING}2.pt", "--out", "out/ens.pt"], f"{MISSING}.pt"),
    "ldvrl-bench agent member": ([f"{MISSING}.pt", "--index", "0", "--out", "out/m.pt"], f"{MISSING}.pt"),
    "ldvrl-bench agent distill": (["--teacher", f"{MISSING}.pt", "--out", "out/d"], f"{MISSING}.pt"),
    "ldvrl-bench weights cfgs": (["--out", EXISTING], EXISTING),  # a file where a folder is asked for
    "ldvrl-bench weights ensure": (["--arch", "yolov9"], "yolov9"),
    "ldvrl-bench weights export-onnx": (["--cfg", f"{MISSING}.cfg", "--weights", f"{MISSING}.weights",
                                         "--out", "out/m.onnx"], f"{MISSING}.cfg"),
    "ldvrl-bench weights init": (["--cfg", f"{MISSING}.cfg", "--out", "out/w.weights"], f"{MISSING}.cfg"),
    "ldvrl-bench agent mirror-symmetrise": ([f"{MISSING}.pt"], f"{MISSING}.pt"),
    "ldvrl-bench weights shipped": (["--jsn"], "--jsn"),  # it takes no values: a mistyped option then
    "ldvrl-bench weights verify": ([f"{MISSING}.onnx"], f"{MISSING}.onnx"),
    "ldvrl-run": (["--model", f"{MISSING}.onnx"], f"{MISSING}.onnx"),
}

# Option groups whose values their own code checks (beyond each command's case above): one case per group.
OPTION_GROUP_CASES: list[tuple[str, list[str], str]] = [
    ("ldvrl-bench evaluate", ["--policy", "servo", "--detector", "yolov4-tiny", "--detector-input", "thermal"],
     "thermal"),
    ("ldvrl-run", ["--model", "weights/dqn.onnx", "--detector", "yolov4-tiny", "--detector-input", "thermal"],
     "thermal"),
    ("ldvrl-run", ["--model", "weights/dqn.onnx", "--source", "camera:x"], "camera:x"),  # sensor sources
    ("ldvrl-bench detector train", ["--data", "out", "--out", "out/run", "--arch", "yolov9n"], "yolov9n"),
    ("ldvrl-bench bench detect", ["--method", "yolo11n", "--input", "depth"], "--input depth"),  # Ultralytics: rgb only
    ("ldvrl-run", ["--model", "weights/dqn.onnx", "--source", f"{MISSING}.mcap"], f"{MISSING}.mcap"),
    ("ldvrl-run", ["--model", "weights/dqn.onnx", "--depth-topic", "/no/such/topic"], "/no/such/topic"),
    ("ldvrl-run", ["--model", "weights/dqn.onnx", "--sink", "mavlink", "--mavlink", "bogus"], "'bogus'"),  # mavlink
]

APPS: dict[str, typer.Typer] = {"ldvrl-bench": bench_app, "ldvrl-run": run_app}
ALL_COMMANDS = [c for prog, app in APPS.items() for c in commands(prog, app)]


def test_every_command_has_a_bad_value_case():
    missing = sorted(set(ALL_COMMANDS) - set(BAD_VALUES))
    assert not missing, f"commands without a bad-value case in BAD_VALUES (add one): {missing}"
    stale = sorted(set(BAD_VALUES) - set(ALL_COMMANDS))
    assert not stale, f"BAD_VALUES names commands that no longer exist: {stale}"


#: Older spellings that keep working, hidden from --help: old command -> the command it is now.
ALIASES = {"ldvrl-bench train-detector": "ldvrl-bench detector train",
           "ldvrl-bench eval-detector": "ldvrl-bench detector eval",
           "ldvrl-bench ship-detector": "ldvrl-bench detector ship",
           "ldvrl-bench darknet-detector": "ldvrl-bench detector darknet",
           "ldvrl-bench ship-agent": "ldvrl-bench agent ship",
           "ldvrl-bench detect": "ldvrl-bench bench detect",
           "ldvrl-bench weights average": "ldvrl-bench agent average",
           "ldvrl-bench weights ensemble": "ldvrl-bench agent ensemble",
           "ldvrl-bench weights mirror-symmetrise": "ldvrl-bench agent mirror-symmetrise"}


@pytest.mark.parametrize("old", sorted(ALIASES))
def test_an_old_spelling_runs_the_same_command_and_is_hidden(old: str, tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / EXISTING).write_text("mine")
    new = ALIASES[old]
    assert old not in ALL_COMMANDS and new in ALL_COMMANDS
    args, named = BAD_VALUES[new]
    assert _invoke(old, args)[:2] == _invoke(new, args)[:2]  # same exit code and error line
    old_help, new_help = _invoke(old, ["--help"])[1], _invoke(new, ["--help"])[1]
    assert old_help.split("Options")[1] == new_help.split("Options")[1]  # the same options


def _invoke(command: str, args: list[str]) -> tuple[int, str, BaseException | None]:
    prog, *sub = command.split()
    res = runner.invoke(APPS[prog], [*sub, *args])
    return res.exit_code, res.output, res.exception


@pytest.mark.parametrize("command", sorted(BAD_VALUES))
def test_a_bad_value_is_one_error_line_and_exit_2(command: str, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # relative paths of the cases resolve here; nothing lands in the checkout
    (tmp_path / EXISTING).write_text("mine")
    args, named = BAD_VALUES[command]
    code, output, exc = _invoke(command, args)
    lines = [line for line in output.splitlines() if line.strip()]
    where = f"{command} {' '.join(args)} -> exit {code}, output {output!r}"
    assert "Traceback" not in output, where
    assert not isinstance(exc, Exception) or isinstance(exc, SystemExit), f"{where}; raised {exc!r}"
    assert code == 2, where
    assert len(lines) == 1, where
    assert lines[0].startswith("error: "), where
    assert named in lines[0], f"the line does not name the bad value {named!r}: {where}"
    written = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
    assert written == [EXISTING], f"{where}: a refused command wrote files: {written}"
    assert (tmp_path / EXISTING).read_text() == "mine", where


@pytest.mark.parametrize(("command", "args", "named"), OPTION_GROUP_CASES)
def test_a_bad_value_of_an_option_group_is_one_error_line(command: str, args: list[str], named: str,
                                                          tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, output, _ = _invoke(command, args)
    lines = [line for line in output.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: ") and named in lines[0], output
    assert "Traceback" not in output and list(tmp_path.iterdir()) == [], output


def test_help_of_every_command_exits_0():
    for command in ALL_COMMANDS:
        code, output, _ = _invoke(command, ["--help"])
        assert code == 0 and "Usage" in output, f"{command} --help -> {code}: {output[:200]!r}"

