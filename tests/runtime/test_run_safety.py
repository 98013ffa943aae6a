"""`ldvrl-run`'s safety rules: the speed envelope, the output rule and lock, interrupted work kept."""

from __future__ import annotations

import json
import math
import os
import signal

import pytest
from policy_models import linear_policy_bytes, steering_weights
from policy_models import metadata as policy_metadata
from run_fixtures import known_recording
from typer.testing import CliRunner

import ldvrl_runtime.cli as run_cli
from ldvrl_runtime.actions import SPEED_CEILING, ActionSpeeds, SpeedEnvelope, VelocityCommand
from ldvrl_runtime.errors import Interrupted, interruptible
from ldvrl_runtime.fileio import output_lock
from ldvrl_runtime.io.sinks import NullSink

runner = CliRunner()
A, B = steering_weights()


def _model(tmp_path, horizontal=2.0, vertical=1.0, yaw=45.0, name="p.onnx"):
    speeds = json.dumps({"horizontal_mps": horizontal, "vertical_mps": vertical, "yaw_rate_dps": yaw})
    p = tmp_path / name
    p.write_bytes(linear_policy_bytes(A, B, meta=policy_metadata(action_speeds=speeds)))
    return p


def run(*args):
    return runner.invoke(run_cli.app, [str(a) for a in args])


def _lines(text):
    return [x for x in text.splitlines() if x.strip()]


# -- the speed envelope ---------------------------------------------------------------------------------------
def test_a_model_beyond_the_hard_ceiling_is_refused_at_load(tmp_path):
    model = _model(tmp_path, horizontal=200.0, vertical=1e9)
    res = run("--model", model, "--source", known_recording(tmp_path / "rec.npz"), "--no-progress")
    assert res.exit_code == 2
    assert _lines(res.output) == [f"error: {model}: its action table's horizontal_mps is 200, beyond the hard "
                                  "ceiling 5 that no --max-horizontal-mps can lift; this model is not flown"]


def test_a_model_exactly_at_the_ceiling_loads(tmp_path):
    model = _model(tmp_path, horizontal=5.0, vertical=2.0, yaw=90.0)
    res = run("--model", model, "--source", known_recording(tmp_path / "rec.npz"), "--no-progress", "--json",
              "--max-horizontal-mps", 5, "--max-vertical-mps", 2, "--max-yaw-rate-dps", 90)
    assert res.exit_code == 0, res.output


def test_a_table_within_the_ceiling_but_beyond_the_envelope_is_clamped_and_counted(tmp_path):
    """The steering policy flies MoveForward twice, TurnLeft once, MoveRight once (run_fixtures)."""
    model = _model(tmp_path, horizontal=3.0, yaw=60.0)
    cmds, out = tmp_path / "cmds.jsonl", tmp_path / "run.json"
    res = run("--model", model, "--source", known_recording(tmp_path / "rec.npz"), "--no-progress",
              "--sink", "jsonl", "--sink-out", cmds, "--out", out, "--max-horizontal-mps", 1.5)
    assert res.exit_code == 0, res.output
    lines = [json.loads(x) for x in cmds.read_text().splitlines()]
    sent = [(x["forward"], x["right"], x["yaw_right"]) for x in lines if x["kind"] == "command"]
    turn = round(math.radians(45.0), 6)  # 60 deg/s clamped to the default 45
    assert sent == [(1.5, 0.0, 0.0), (0.0, 0.0, -turn), (0.0, 1.5, 0.0), (1.5, 0.0, 0.0)]
    record = json.loads(out.read_text())["results"]
    assert record["sink"]["counts"]["clamped"] == 4
    assert record["sink"]["envelope"] == {"max_horizontal_mps": 1.5, "max_vertical_mps": 1.0,
                                          "max_yaw_rate_dps": 45.0}
    assert "the sink clamps (horizontal_mps 3 -> --max-horizontal-mps 1.5; yaw_rate_dps 60 -> " \
           "--max-yaw-rate-dps 45)" in res.stderr


@pytest.mark.parametrize(("option", "value", "limit"), [("--max-horizontal-mps", "5.01", 5),
                                                        ("--max-vertical-mps", "2.5", 2),
                                                        ("--max-yaw-rate-dps", "0", 90),
                                                        ("--max-yaw-rate-dps", "nan", 90)])
def test_an_envelope_beyond_the_ceiling_is_refused(tmp_path, option, value, limit):
    res = run("--model", _model(tmp_path), "--source", known_recording(tmp_path / "rec.npz"), option, value)
    assert res.exit_code == 2
    assert _lines(res.output) == [f"error: {option} must be a number in (0, {limit}] (the hard ceiling), "
                                  f"got {float(value)!r}"]


def test_the_default_envelope_is_the_shipped_table_and_lets_it_through_unchanged():
    env, speeds = SpeedEnvelope(), ActionSpeeds()
    assert (env.max_horizontal_mps, env.max_vertical_mps, env.max_yaw_rate_dps) == (2.0, 1.0, 45.0)
    assert env.check_model(speeds, "m") == []
    for a in range(8):
        assert env.clamp(speeds.command(a)) == speeds.command(a)
    assert SPEED_CEILING == ActionSpeeds(5.0, 2.0, 90.0)


def test_the_sink_clamps_a_diagonal_by_its_norm_and_zeroes_non_finite_components():
    sink = NullSink(envelope=SpeedEnvelope(2.0, 1.0, 45.0))
    sink.send(VelocityCommand(3.0, 4.0, -7.0, float("nan")), 0.1)
    assert sink.last == VelocityCommand(1.2, 1.6, -1.0, 0.0)  # |(3, 4)| = 5 -> scaled by 2/5
    sink.send(VelocityCommand(0.0, 2.0, 1.0, -math.radians(45)), 0.2)  # exactly at every limit: unchanged
    assert sink.counts["clamped"] == 1


# -- outputs ---------------------------------------------------------------------------------------------------
def test_out_and_sink_out_naming_the_same_file_are_refused_before_any_work(tmp_path):
    p = tmp_path / "x.json"
    res = run("--model", _model(tmp_path), "--source", known_recording(tmp_path / "rec.npz"), "--sink", "jsonl",
              "--sink-out", p, "--out", tmp_path / "." / "x.json")
    assert res.exit_code == 2
    assert _lines(res.output) == [f"error: --sink-out {p} and --out are the same path: name two different ones"]
    assert not p.exists()


def test_an_existing_out_is_refused_and_replaced_with_force(tmp_path):
    model, rec, dest = _model(tmp_path), known_recording(tmp_path / "rec.npz"), tmp_path / "run.json"
    dest.write_text("mine")
    res = run("--model", model, "--source", rec, "--out", dest, "--no-progress")
    assert res.exit_code == 2
    assert _lines(res.output) == [f"error: --out {dest} exists; pass --force to replace it"]
    assert dest.read_text() == "mine"
    assert run("--model", model, "--source", rec, "--out", dest, "--no-progress", "--force").exit_code == 0
    assert json.loads(dest.read_text())["kind"] == "ldvrl-run"


def test_a_second_writer_of_the_same_out_is_refused_naming_the_holder(tmp_path):
    dest = tmp_path / "run.json"
    with output_lock(dest):
        res = run("--model", _model(tmp_path), "--source", known_recording(tmp_path / "rec.npz"), "--out", dest,
                  "--no-progress")
    assert res.exit_code == 2
    assert _lines(res.output) == [f"error: --out {dest} is in use by another process (PID {os.getpid()}, lock "
                                  f"{tmp_path / '.run.json.lock'}): wait for it to finish or choose another --out"]
    assert not dest.exists() and not (tmp_path / ".run.json.lock").exists()  # released, and nothing written


@pytest.mark.parametrize("threads", ["0", "10000"])
def test_threads_beyond_the_machine_are_refused(tmp_path, threads):
    res = run("--model", _model(tmp_path), "--threads", threads)
    assert res.exit_code == 2 and len(_lines(res.output)) == 1 and "--threads" in res.output


# -- interrupted work is kept ----------------------------------------------------------------------------------
@pytest.mark.parametrize(("signum", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_run_writes_the_finished_episodes(tmp_path, monkeypatch, signum, code):
    real_serve = run_cli.serve

    def serve_then_signal(src, tracker, snk, *, detector_for, on_episode, **passed):
        def first_then_stop(rec):
            on_episode(rec)
            os.kill(os.getpid(), signum)  # a real signal, through the handler ldvrl-run installs

        return real_serve(src, tracker, snk, detector_for=detector_for, on_episode=first_then_stop, **passed)

    monkeypatch.setattr(run_cli, "serve", serve_then_signal)
    dest = tmp_path / "run.json"
    res = run("--model", _model(tmp_path), "--source", known_recording(tmp_path / "rec.npz"), "--out", dest,
              "--no-progress")
    assert res.exit_code == code
    name = signal.Signals(signum).name
    assert _lines(res.output) == [f"interrupted ({name}): 1 finished episode(s) written to {dest} "
                                  "(interrupted: true)"]
    results = json.loads(dest.read_text())["results"]
    assert results["interrupted"] is True and results["reason"] == name
    assert results["episodes"] == 1 and [e["outcome"] for e in results["per_episode"]] == ["success"]
    assert results["sink"]["counts"]["failsafe"] == 1  # the sink still closed with its Hover


def test_interruptible_restores_the_handlers_it_replaced():
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    with pytest.raises(Interrupted) as e, interruptible():
        os.kill(os.getpid(), signal.SIGTERM)
    assert e.value.code == 143 and e.value.reason == "SIGTERM"
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_the_runtime_flies_the_speeds_written_in_the_models_metadata(tmp_path):
    """A non-default table inside the envelope: each command carries the model's speeds, not the defaults."""
    model = _model(tmp_path, horizontal=1.25, yaw=30.0)
    cmds = tmp_path / "cmds.jsonl"
    res = run("--model", model, "--source", known_recording(tmp_path / "rec.npz"), "--no-progress",
              "--sink", "jsonl", "--sink-out", cmds)
    assert res.exit_code == 0, res.output
    sent = [(x["forward"], x["right"], x["yaw_right"]) for x in map(json.loads, cmds.read_text().splitlines())
            if x["kind"] == "command"]
    turn = round(math.radians(30.0), 6)  # 0.523599
    assert sent == [(1.25, 0.0, 0.0), (0.0, 0.0, -turn), (0.0, 1.25, 0.0), (1.25, 0.0, 0.0)]
    assert "clamps" not in res.output
