"""`ldvrl-bench bench mavlink`: both loops on the same seed, the equality and the latency, written as record + table."""

from __future__ import annotations

import json

from cli_output import one_line_error
from typer.testing import CliRunner

from ldvrl_bench.cli import app

runner = CliRunner()


def test_one_episode_over_mavlink_and_in_process_writes_the_record_and_the_table(tmp_path):
    out = tmp_path / "mav"
    res = runner.invoke(app, ["bench", "mavlink", "--episodes", "1", "--mavlink-rate", "50", "--out", str(out)])
    assert res.exit_code == 0, res.output
    record = json.loads((out / "mavlink.json").read_text())
    r = record["results"]
    assert record["kind"] == "bench-mavlink" and record["config"]["rate_hz"] == 50.0
    assert r["env_seeds"] == [1]  # evaluation seed 0's first env seed (odd: evaluation)
    assert r["same_actions"] and r["differing_decisions"] == 0 and r["same_outcomes"] and r["success_equal"]
    n = r["in_process"]["decisions"]
    assert r["compared_decisions"] == n == r["mavlink"]["decisions"] == r["in_process"]["lengths"][0]
    assert r["mavlink"]["frame_to_command_ms"]["n"] == n == r["in_process"]["frame_to_command_ms"]["n"]
    assert r["mavlink"]["vehicle_flew"] == {"offboard": n}
    assert r["added_latency_ms"]["p50_ms"] == r["mavlink"]["frame_to_command_ms"]["p50_ms"] - \
        r["in_process"]["frame_to_command_ms"]["p50_ms"]
    table = (out / "mavlink.md").read_text()
    assert "| loop | success rate [95% CI] |" in table and "Same action at every decision: **yes**" in table
    assert table in res.output  # what it printed is what it wrote


def test_an_out_folder_with_files_is_refused_without_force(tmp_path):
    (tmp_path / "mine.txt").write_text("x")
    line = one_line_error(runner.invoke(app, ["bench", "mavlink", "--episodes", "1", "--out", str(tmp_path)]))
    assert "already holds files; pass --force" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.txt"]


def test_a_rate_px4_would_drop_or_the_sink_never_sends_is_refused():
    for rate in ("2", "50.5"):
        line = one_line_error(runner.invoke(app, ["bench", "mavlink", "--mavlink-rate", rate]))
        assert f"--mavlink-rate {float(rate)!r} Hz is out of range" in line and "2 < rate <= 50" in line


def test_an_unknown_stepping_is_refused_naming_both():
    line = one_line_error(runner.invoke(app, ["bench", "mavlink", "--stepping", "fast"]))
    assert line == "error: --stepping must be one of lockstep, realtime, got 'fast'"
