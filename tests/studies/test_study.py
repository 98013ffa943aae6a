"""A study end to end on the toy task: trials, records, resume after a kill with no trial lost or run twice,
a failing trial retried then reported, the choice on validation, the one sealed test read, the report."""

import json
import signal

import pytest
from cli_output import one_line_error
from conftest import TOY_SPEC
from typer.testing import CliRunner

import ldvrl_bench.studies.study as study_module
from ldvrl_bench.cli import app
from ldvrl_bench.studies.executor import SerialExecutor
from ldvrl_bench.studies.ledger import Ledger
from ldvrl_bench.studies.report import write_report
from ldvrl_bench.studies.spec import parse_spec
from ldvrl_bench.studies.store import Store
from ldvrl_bench.studies.study import run_study, select, status
from ldvrl_bench.studies.trials import run_trial
from ldvrl_runtime.errors import Interrupted

runner = CliRunner()
NAMES = ["a-s0", "a-s1", "b-s0", "servo"]


def counting(calls, fail=None):
    """run_trial, counting calls by trial name; ``fail(name, n)`` may raise on the n-th call of a trial."""
    def fn(task):
        calls.append(task["name"])
        if fail is not None:
            fail(task["name"], calls.count(task["name"]))
        return run_trial(task)
    return fn


def test_a_killed_study_resumes_with_no_trial_lost_or_run_twice(tmp_path, monkeypatch):
    spec = parse_spec(TOY_SPEC)
    calls = []

    def kill_on_b(name, n):
        if name == "b-s0" and n == 1:
            raise KeyboardInterrupt  # the study is killed while its third trial runs

    monkeypatch.setattr(study_module, "run_trial", counting(calls, kill_on_b))
    with pytest.raises(KeyboardInterrupt):
        run_study(spec, tmp_path / "s", executor=SerialExecutor(retries=0), log=False)
    store = Store(tmp_path / "s")
    assert [n for n in NAMES if store.record(n)] == ["a-s0", "a-s1"] and not (tmp_path / "s" / "choice.json").exists()
    st = run_study(spec, tmp_path / "s", executor=SerialExecutor(retries=0), log=False)
    assert calls == ["a-s0", "a-s1", "b-s0", "b-s0", "servo"]  # the finished two were not run again
    assert st["counts"] == {"done": 4, "failed": 0, "pending": 0}
    assert sorted(p.name for p in (tmp_path / "s" / "trials").iterdir()) == sorted(NAMES)  # each once
    again = run_study(spec, tmp_path / "s", executor=SerialExecutor(retries=0), log=False)
    assert calls == ["a-s0", "a-s1", "b-s0", "b-s0", "servo"] and again["counts"]["done"] == 4  # nothing redone
    # every completed `study run` is logged (the killed one never finished): what each ran, on which executor
    assert [(r["executor"], r["trials_run"], r["trials_done_before"]) for r in store.runs()] == \
        [("serial", 2, 2), ("serial", 0, 4)]
    # the choice read validation only; the sealed split was read once, for the chosen candidate
    assert st["choice"]["split"] == "validation" and st["choice"]["chosen"] in ("a", "b")
    assert st["test"]["split"] == "test3" and st["test"]["candidate"] == st["choice"]["chosen"]
    assert st["looks"] == {"test3": {"reads": 1, "candidates": 1}}
    assert set(st["test"]["baselines"]) == {"servo"}  # the reference flew the same test episodes


def test_a_changed_config_runs_the_trial_again_and_keeps_the_old_one(tmp_path):
    spec = parse_spec(TOY_SPEC)
    run_study(spec, tmp_path / "s", executor=SerialExecutor(), log=False, read_test_split=False, only=["a-s0"])
    old_key = Store(tmp_path / "s").record("a-s0")["key"]
    # same study folder, another spec: refused (one folder, one study)
    with pytest.raises(ValueError, match="holds another study"):
        run_study(parse_spec(TOY_SPEC.replace("episodes = 2", "episodes = 1", 1)), tmp_path / "s",
                  executor=SerialExecutor(), log=False)
    assert Store(tmp_path / "s").record("a-s0")["key"] == old_key


def test_a_failing_trial_is_retried_then_reported_never_dropped(tmp_path, monkeypatch):
    calls = []

    def servo_breaks(name, n):
        if name == "servo":
            raise RuntimeError(f"simulated crash {n}")

    monkeypatch.setattr(study_module, "run_trial", counting(calls, servo_breaks))
    st = run_study(parse_spec(TOY_SPEC), tmp_path / "s", executor=SerialExecutor(retries=2), log=False)
    assert calls.count("servo") == 3  # one try and two retries
    assert st["counts"] == {"done": 3, "failed": 1, "pending": 0}
    assert st["failures"] == {"servo": "RuntimeError: simulated crash 3"}
    assert st["choice"] is None and st["test"] is None  # no choice while a trial is missing
    md = write_report(parse_spec(TOY_SPEC), Store(tmp_path / "s"), "toy.toml")[0].read_text()
    assert "| servo | **failed**: RuntimeError: simulated crash 3 |" in md
    # once the cause is gone, a rerun runs just that trial and completes the study
    monkeypatch.setattr(study_module, "run_trial", counting(calls))
    st = run_study(parse_spec(TOY_SPEC), tmp_path / "s", executor=SerialExecutor(retries=2), log=False)
    assert calls[-1] == "servo" and calls.count("a-s0") == 1 and st["counts"]["failed"] == 0 and st["choice"]


def test_the_ledger_lets_a_split_judge_one_candidate(tmp_path):
    ledger = Ledger(tmp_path)
    ledger.record_read("test3", "a", ["sha-a1", "sha-a0"])
    ledger.record_read("test3", "a", ["sha-a0", "sha-a1"])  # the same candidate again: one more look
    with pytest.raises(ValueError, match=r"test split 'test3' has already judged candidate 'a' .*declare a fresh"):
        ledger.record_read("test3", "b", ["sha-b"])
    with pytest.raises(ValueError, match="already judged candidate 'a'"):
        ledger.record_read("test3", "a", ["sha-a0", "sha-other"])  # same name, other model bytes
    ledger.record_read("test4", "b", ["sha-b"])
    assert ledger.looks() == {"test3": {"reads": 2, "candidates": 1}, "test4": {"reads": 1, "candidates": 1}}
    assert len(ledger.entries()) == 3  # the refused reads were never recorded


def test_the_machine_ledger_spends_a_split_for_every_study(tmp_path):
    machine = tmp_path / "machine.jsonl"
    Ledger(tmp_path / "study-a", shared=machine).record_read("test3", "band-50", ["sha-1"])
    other = Ledger(tmp_path / "study-b", shared=machine)
    with pytest.raises(ValueError, match="test split 'test3' has already judged candidate 'band-50'"):
        other.record_read("test3", "band-25", ["sha-2"])  # another study, same machine: refused
    Ledger(tmp_path / "study-c").record_read("test3", "band-25", ["sha-2"])  # without the machine ledger: its own
    assert [e["study"] for e in other.entries(machine)] == [str(tmp_path / "study-a")]


def test_a_smoke_budget_never_reads_the_sealed_split(tmp_path):
    spec = parse_spec(TOY_SPEC.replace("seeds = [5]", "seeds = [5]\ntest = false"))
    st = run_study(spec, tmp_path / "s", executor=SerialExecutor(), budget="tiny", log=False)
    assert st["choice"] is not None and st["test"] is None and st["looks"] == {}
    assert not (tmp_path / "cache" / "ledger.jsonl").exists()
    # as written, the same spec reads it, and the machine's ledger records it
    st = run_study(spec, tmp_path / "s2", executor=SerialExecutor(), log=False)
    assert st["test"] is not None and len(Ledger(tmp_path).entries(tmp_path / "cache" / "ledger.jsonl")) == 1


def test_selection_takes_the_highest_mean_then_the_higher_lower_bound(monkeypatch):
    spec = parse_spec(TOY_SPEC)
    cands = [{"candidate": "a", "trials": [], "models": [], "per_trial": {},
              "summary": {"success_rate": 0.8, "success_rate_ci95": [0.5, 1.0]}},
             {"candidate": "b", "trials": [], "models": [], "per_trial": {},
              "summary": {"success_rate": 0.8, "success_rate_ci95": [0.6, 0.9]}},
             {"candidate": "c", "trials": [], "models": [], "per_trial": {},
              "summary": {"success_rate": 0.7, "success_rate_ci95": [0.65, 0.75]}}]
    monkeypatch.setattr(study_module, "candidates", lambda spec, store: cands)
    assert select(spec, None)["chosen"] == "b"
    cands[1]["summary"]["success_rate_ci95"] = [0.5, 1.0]  # a full tie: by name
    assert select(spec, None)["chosen"] == "a"


def test_the_cli_runs_reports_and_refuses_in_one_line(toy_spec_file, tmp_path):
    out = tmp_path / "study"
    res = runner.invoke(app, ["study", "run", str(toy_spec_file), "--executor", "serial", "--out", str(out),
                              "--budget", "tiny"])
    assert res.exit_code == 0, res.output
    assert "study toy: 3 done, 0 failed, 0 pending" in res.output
    md = (out / "report.md").read_text()
    assert "| test3 | sealed test | 1 | 1 |" in md and "| validation | validation (choice) | 2 |" in md
    assert "ldvrl-bench study run" in md and "--budget tiny" in md
    assert "data:image/png;base64," in (out / "report.html").read_text()
    assert (out / "table.csv").read_text().splitlines()[0].startswith("candidate,seeds,")
    st = json.loads(runner.invoke(app, ["study", "status", str(out), "--json"]).output)
    assert st["counts"] == {"done": 3, "failed": 0, "pending": 0} and st["looks"]["test3"]["candidates"] == 1
    res = runner.invoke(app, ["study", "run", str(toy_spec_file), "--executor", "serial", "--out", str(out),
                              "--budget", "tiny"])
    assert res.exit_code == 0 and "3 done before, 0 to run" in res.output
    assert "--only 'zzz' is not a trial" in one_line_error(runner.invoke(app, [
        "study", "run", str(toy_spec_file), "--executor", "serial", "--out", str(out), "--budget", "tiny",
        "--only", "zzz"]))
    assert "study spec 'nope.toml' is neither a file" in one_line_error(runner.invoke(app, ["study", "run",
                                                                                            "nope.toml"]))
    assert "--executor 'slurm'" in one_line_error(runner.invoke(app, ["study", "run", str(toy_spec_file),
                                                                      "--executor", "slurm"]))


def test_an_interrupted_study_says_what_it_kept_exits_143_and_continues(toy_spec_file, tmp_path, monkeypatch):
    calls = []

    def sigterm_on_the_second(name, n):
        if len(calls) == 2 and n == 1:
            raise Interrupted(signal.SIGTERM)  # what interruptible() raises on SIGTERM

    monkeypatch.setattr(study_module, "run_trial", counting(calls, sigterm_on_the_second))
    out = tmp_path / "study"
    res = runner.invoke(app, ["study", "run", str(toy_spec_file), "--executor", "serial", "--out", str(out)])
    assert res.exit_code == 143
    assert res.output.strip().splitlines()[-1] == (f"interrupted (SIGTERM): 1 of 4 trials done and kept in {out}; "
                                                   f"the same command continues the study")
    assert Store(out).runs()[-1]["interrupted"] is True and Store(out).runs()[-1]["reason"] == "SIGTERM"
    res = runner.invoke(app, ["study", "run", str(toy_spec_file), "--executor", "serial", "--out", str(out)])
    assert res.exit_code == 0 and "1 done before, 3 to run" in res.output and calls.count("a-s0") == 1


def test_status_of_a_folder_without_a_study_is_one_line(tmp_path):
    assert "holds no study" in one_line_error(runner.invoke(app, ["study", "status", str(tmp_path)]))
    assert status  # imported for the API


def test_only_says_which_trials_it_leaves_for_a_later_run(tmp_path):
    import io

    spec = parse_spec(TOY_SPEC)
    first, second = io.StringIO(), io.StringIO()
    run_study(spec, tmp_path / "s", executor=SerialExecutor(), log=first, read_test_split=False, only=["a-s0"])
    assert "4 trials, 0 done before, 1 to run, 3 left for a later run (--only)" in first.getvalue()
    run_study(spec, tmp_path / "s", executor=SerialExecutor(), log=second, read_test_split=False, only=["a-s1"])
    assert "4 trials, 1 done before, 1 to run, 2 left for a later run (--only)" in second.getvalue()
    assert "[2/4] a-s1: done" in second.getvalue()  # counted after the one done before


def test_the_study_process_flies_its_test_read_on_the_study_s_threads(tmp_path):
    """The choice and the test read run in the driver: it takes the study's thread count, not torch's default
    (a second run with every trial done runs no trial, so only the driver's own setting can set it)."""
    import torch

    spec = parse_spec(TOY_SPEC).with_budget("tiny")
    run_study(spec, tmp_path / "s", executor=SerialExecutor(), log=False, read_test_split=False)
    torch.set_num_threads(2)
    try:
        st = run_study(spec, tmp_path / "s", executor=SerialExecutor(), log=False, threads=1)
        assert st["test"] is not None  # the test read ran in this process
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(1)
