"""`ldvrl-run` through typer's CliRunner: replay agreement, the summary, sinks, bad model files, missing sources."""

from __future__ import annotations

import json
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
from policy_models import linear_policy_bytes, steering_weights, write_policy
from policy_models import metadata as policy_metadata
from run_fixtures import POLICY_ACTIONS, known_recording
from typer.testing import CliRunner

import ldvrl_runtime.io as rio
from ldvrl_runtime.cli import app, parse_seeds

runner = CliRunner()


@pytest.fixture()
def files(tmp_path):
    return write_policy(tmp_path / "p.onnx"), known_recording(tmp_path / "rec.npz")


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def test_replay_reports_agreement_success_latency_and_faults_as_json(files):
    model, rec = files
    res = run("--model", model, "--source", rec, "--json", "--no-progress")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["episodes"] == 2 and out["decisions"] == 4
    assert out["agreement"] == 0.75 and out["compared_decisions"] == 4
    assert out["success_rate"] == 0.5 and out["outcomes_from"] == "recording"
    assert out["success_ci95"] == [0.0, 1.0]
    assert out["outcomes"] == {"success": 1, "lost": 1}
    assert out["mean_length"] == 2.0
    assert {"detect", "preprocess", "infer", "total"} <= set(out["stages"])
    assert out["stages"]["total"]["n"] == 4 and out["p50_ms"] == out["stages"]["total"]["p50_ms"] > 0
    assert out["p99_ms"] >= out["p50_ms"]
    assert sum(out["faults"].values()) == 0
    assert out["policy"]["encoder"] == "stack"


def test_the_table_summary_names_each_figure(files):
    model, rec = files
    res = run("--model", model, "--source", rec, "--no-progress")
    assert res.exit_code == 0, res.output
    for text in ("success rate (recording)", "0.500", "agreement with recorded actions", "0.7500 of 4",
                 "infer p50 / p99 ms", "frame faults", "none"):
        assert text in res.stdout
    assert " ".join(res.stdout.replace("│", " ").split()).count("expected below 1: the recording keeps uint8 "
                                                                  "depth codes") == 1


def test_the_jsonl_sink_gets_every_command_then_the_failsafe(files, tmp_path):
    model, rec = files
    out = tmp_path / "cmds.jsonl"
    res = run("--model", model, "--source", rec, "--sink", "jsonl", "--sink-out", out, "--no-progress", "--json")
    assert res.exit_code == 0, res.output
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x.get("action") for x in lines] == [*POLICY_ACTIONS, None]
    assert lines[-1]["kind"] == "failsafe"
    assert [x["t"] for x in lines[:4]] == [0.5, 1.0, 0.5, 1.0]  # per-episode clock


def test_the_result_record_is_written_and_never_overwritten(files, tmp_path):
    model, rec = files
    dest = tmp_path / "run.json"
    assert run("--model", model, "--source", rec, "--out", dest, "--no-progress").exit_code == 0
    record = json.loads(dest.read_text())
    assert record["kind"] == "ldvrl-run" and len(record["results"]["per_episode"]) == 2
    res = run("--model", model, "--source", rec, "--out", dest, "--no-progress")
    assert res.exit_code == 2 and "exists" in res.stderr


A, B = steering_weights()


@pytest.mark.parametrize("data, needle", [
    (b"", "is empty"),
    (b"not onnx" * 20, "ONNX Runtime could not load"),
    (linear_policy_bytes(A, B, meta={}), "lacks metadata"),
    (linear_policy_bytes(A, B, frames_name="rgb"), "inputs are"),
    (linear_policy_bytes(A, B, meta=policy_metadata(n_actions=6)), "ldvrl.n_actions is 6"),
])
def test_bad_model_files_are_one_line_errors_with_exit_2(files, tmp_path, data, needle):
    _, rec = files
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(data)
    res = run("--model", bad, "--source", rec, "--no-progress")
    assert res.exit_code == 2
    assert res.stderr.startswith("error: ") and needle in res.stderr
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.output


def test_a_checksum_mismatch_is_refused(files, tmp_path):
    model, rec = files
    (tmp_path / "manifest.json").write_text(json.dumps({"files": {"p.onnx": {"sha256": "0" * 64}}}))
    res = run("--model", model, "--source", rec, "--no-progress")
    assert res.exit_code == 2 and "does not match" in res.stderr


def test_an_uninstalled_simulator_names_the_extra_to_install(files, monkeypatch):
    model, _ = files
    monkeypatch.setattr(rio.metadata, "entry_points", lambda group: [])
    res = run("--model", model, "--no-progress")
    assert res.exit_code == 2
    assert "no source 'sim' is installed" in res.stderr and "pip install 'ldvrl-bench[sim]'" in res.stderr


def test_a_simulator_whose_packages_are_missing_names_the_extra(files, monkeypatch):
    model, _ = files
    ep = metadata.EntryPoint("sim", "a_package_that_is_not_installed.source:make", rio.SOURCE_GROUP)
    monkeypatch.setattr(rio.metadata, "entry_points", lambda group: [ep])
    res = run("--model", model, "--no-progress")
    assert res.exit_code == 2
    assert "needs packages that are not installed" in res.stderr and "ldvrl-bench[sim]" in res.stderr


def test_bad_options_are_one_line_errors(files):
    model, rec = files
    res = run("--model", model, "--source", rec, "--detector", "sonar")
    assert res.exit_code == 2 and "unknown detector 'sonar'" in res.stderr
    res = run("--model", model, "--source", rec, "--seeds", "a-b")
    assert res.exit_code == 2 and "--seeds must be integers" in res.stderr
    res = run("--model", model, "--source", rec, "--episodes", "5")
    assert res.exit_code == 2 and "holds 2 episode(s)" in res.stderr
    res = run("--model", model, "--source", rec, "--sink", "jsonl")
    assert res.exit_code == 2 and "--sink-out" in res.stderr


def test_version_lists_the_libraries_and_sources():
    res = run("--version")
    assert res.exit_code == 0
    assert res.stdout.startswith("ldvrl_runtime ") and "onnxruntime" in res.stdout
    sources = next(line for line in res.stdout.splitlines() if line.startswith("sources: "))
    # both entry points of this package, then the file kinds the dispatch reads
    assert sources.startswith("sources: sim, sim-mavlink (and files: recordings .npz, ROS 2 bags .mcap/.db3,")


def test_parse_seeds():
    assert parse_seeds("0-2,5") == [0, 1, 2, 5]
    with pytest.raises(ValueError, match="non-negative"):
        parse_seeds("-1")


def test_a_missing_relative_path_falls_back_to_the_shipped_file(tmp_path, monkeypatch):
    from ldvrl_runtime import paths
    from ldvrl_runtime.cli import shipped_or_given

    shipped = tmp_path / "share"
    (shipped / "weights").mkdir(parents=True)
    write_policy(shipped / "weights" / "dqn.onnx")
    monkeypatch.setattr(paths, "shipped_dir", lambda folder: shipped / folder)
    monkeypatch.chdir(tmp_path)
    assert shipped_or_given(Path("weights/dqn.onnx"), "weights") == shipped / "weights" / "dqn.onnx"
    assert shipped_or_given(Path("weights/other.onnx"), "weights") == Path("weights/other.onnx")
    local = write_policy(tmp_path / "dqn.onnx")
    assert shipped_or_given(Path("dqn.onnx"), "weights") == Path("dqn.onnx") and local.exists()


SHIPPED_ONNX = Path(__file__).resolve().parents[2] / "weights" / "dqn.onnx"
SHIPPED_RECORDING = Path(__file__).resolve().parents[2] / "datasets" / "dqn-episodes.npz"


@pytest.mark.skipif(not SHIPPED_ONNX.is_file(), reason="weights/dqn.onnx is not exported yet")
def test_the_shipped_model_replays_the_shipped_recording():
    res = run("--model", SHIPPED_ONNX, "--source", SHIPPED_RECORDING, "--json", "--no-progress")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    # uint8 depth in the recording vs float32 when it was recorded: near-ties may flip (for the shipped network 1
    # of 243, docs/runtime.md); a preprocessing bug (a box left in pixels, depth codes not dequantised) drops
    # agreement far below this. The count is the recording's own, read here from its arrays.
    with np.load(SHIPPED_RECORDING) as z:
        decisions = len(z["actions"])
    assert out["compared_decisions"] == decisions and out["agreement"] >= 0.98
    assert out["policy"]["checked_against_manifest"] is True
