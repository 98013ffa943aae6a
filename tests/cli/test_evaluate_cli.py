"""`ldvrl-bench evaluate` and `plot`: messages for bad requests, the notice before a large one."""

import importlib
import json

import pytest
from cli_output import one_line_error
from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_bench.cli.evaluate import parse_seeds

evaluate_cli = importlib.import_module("ldvrl_bench.cli.evaluate")  # the package attribute is the command

runner = CliRunner(env={"COLUMNS": "250"})



def test_parse_seeds():
    assert parse_seeds("0,2") == [0, 2] and parse_seeds("3-5") == [3, 4, 5] and parse_seeds("4") == [4]
    with pytest.raises(ValueError, match=r"range '5-1' is reversed: write it low-high, e\.g\. 1-5"):
        parse_seeds("5-1")
    with pytest.raises(ValueError, match="integers"):
        parse_seeds("a")
    with pytest.raises(ValueError, match="non-negative"):
        parse_seeds("-3")


def test_bad_requests_get_one_line(tmp_path):
    msg = one_line_error(runner.invoke(app, ["evaluate", "--policy", "servo", "--env", "toy", "--seeds", "5-1"]))
    assert "reversed" in msg
    x = tmp_path / "x.json"
    x.write_text("{}")
    msg = one_line_error(runner.invoke(app, ["evaluate", "--run", str(x)]))
    assert f"{x} is neither a run directory nor a .pt model file" in msg
    msg = one_line_error(runner.invoke(app, ["evaluate", "--run", str(tmp_path / "gone.pt")]))
    assert "gone.pt does not exist" in msg
    msg = one_line_error(runner.invoke(app, ["evaluate", "--policy", "greedy", "--env", "toy"]))
    assert "greedy" in msg and "servo" in msg


def test_a_large_request_says_how_many_episodes_it_runs(monkeypatch):
    assert evaluate_cli.ANNOUNCE_EPISODES == 1_000
    monkeypatch.setattr(evaluate_cli, "ANNOUNCE_EPISODES", 5)  # a cheap stand-in for > 1,000
    res = runner.invoke(app, ["evaluate", "--policy", "servo", "--env", "toy", "--episodes", "3", "--seeds", "0-1",
                              "--no-progress", "--n-boot", "100", "--json"])
    assert res.exit_code == 0, res.output
    assert "evaluate: running 6 episodes" in res.output
    small = runner.invoke(app, ["evaluate", "--policy", "servo", "--env", "toy", "--episodes", "2",
                                "--no-progress", "--n-boot", "100"])
    assert small.exit_code == 0 and "running" not in small.output


def test_plot_skips_patterns_that_match_nothing(tmp_path):
    from tests.evaluation.test_evaluate import _fake_run

    _fake_run(tmp_path / "runs" / "dqn-s0", "dqn", 0, list(range(1, 30)))
    _fake_run(tmp_path / "runs" / "dqn-s1", "dqn", 1, list(range(2, 31)))
    res = runner.invoke(app, ["plot", str(tmp_path / "runs" / "dqn-s*"), str(tmp_path / "runs" / "ddpg-s*"),
                              "--out", str(tmp_path / "out" / "figs"), "--window", "2"])
    assert res.exit_code == 0, res.output
    assert "ddpg-s* matched no run directory; skipped" in res.output
    assert (tmp_path / "out" / "figs" / "fig8_dqn_length.png").is_file()
    assert not (tmp_path / "out" / "figs" / "fig9_ddpg_length.png").exists()
    msg = one_line_error(runner.invoke(app, ["plot", str(tmp_path / "nothing-*"), "--out", str(tmp_path / "o")]))
    assert "no training runs" in msg and "nothing-*" in msg


@pytest.mark.slow
def test_suite_cells_run_as_ray_tasks_and_give_the_serial_suite(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    monkeypatch.setenv("LDVRL_CACHE_DIR", str(tmp_path / "cache"))
    args = ["evaluate", "--suite", "smoke", "--policy", "servo", "--episodes", "1", "--split", "validation2",
            "--no-progress"]
    ray_out, serial_out = tmp_path / "ray", tmp_path / "serial"
    res = runner.invoke(app, [*args, "--executor", "ray", "--out", str(ray_out)])
    assert res.exit_code == 0, res.output
    for cond in ("as-trained", "on-path", "box-noise", "action-latency"):  # the smoke suite, one task each
        assert f"{cond}: 1 cell done" in res.output
    assert res.exit_code == 0 and runner.invoke(app, [*args, "--out", str(serial_out)]).exit_code == 0
    by_ray, by_serial = (json.loads((d / "suite.json").read_text())["results"]["cells"] for d in (ray_out, serial_out))
    assert [(c["condition"], c["summary"]) for c in by_ray] == [(c["condition"], c["summary"]) for c in by_serial]
    assert "--executor ray needs --out" in one_line_error(runner.invoke(app, [*args, "--executor", "ray"]))
    assert "--executor only applies with --suite" in one_line_error(runner.invoke(app, [
        "evaluate", "--policy", "servo", "--executor", "ray"]))
