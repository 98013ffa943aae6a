"""The shared options: --threads (one policy: default 1, applied to torch before the first tensor op) and plural."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import typer
from cli_output import one_line_error
from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_bench.cli.options import plural, use_threads
from ldvrl_runtime.configs import usable_cpus

runner = CliRunner(env={"COLUMNS": "200"})
THREADED = [["evaluate"], ["export"], ["dataset", "record"], ["dataset", "episodes"], ["dataset", "detect"],
            ["dataset", "bag"], ["bench", "env"], ["bench", "replay"], ["bench", "mavlink"], ["bench", "pipeline"],
            ["bench", "quantize"], ["bench", "update"]]  # train's None is its RunConfig's 1 (test_train_cli)


def test_plural():
    assert [plural(1, "cell"), plural(4, "cell"), plural(0, "episode"), plural(2, "batch", "batches"),
            plural(1200, "frame")] == ["1 cell", "4 cells", "0 episodes", "2 batches", "1,200 frames"]


def test_use_threads_sets_torch_and_openmp_in_a_fresh_process():
    code = ("import torch; from ldvrl_bench.cli.options import use_threads; import os; n = use_threads(1); "
            "print(n, torch.get_num_threads(), torch.get_num_interop_threads(), os.environ['OMP_NUM_THREADS'])")
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120,
                         check=True)
    assert res.stdout.split() == ["1", "1", "1", "1"]


def test_a_thread_count_above_four_per_cpu_is_refused_naming_the_range():
    with pytest.raises(ValueError, match=rf"--threads must be an integer in \[1, {4 * usable_cpus()}\]"):
        use_threads(4 * usable_cpus() + 1)


@pytest.mark.parametrize("command", THREADED, ids=" ".join)
def test_every_command_that_runs_torch_or_ort_takes_threads_defaulting_to_1(command):
    click_cmd = typer.main.get_command(app)
    for name in command:
        click_cmd = click_cmd.commands[name]  # type: ignore[attr-defined]
    (opt,) = [p for p in click_cmd.params if "--threads" in getattr(p, "opts", ())]
    assert opt.default == 1


def test_evaluate_refuses_a_bad_thread_count_in_one_line():
    res = runner.invoke(app, ["evaluate", "--policy", "servo", "--threads", str(4 * usable_cpus() + 1)])
    assert one_line_error(res).startswith("error: --threads must be an integer in [1, ")
