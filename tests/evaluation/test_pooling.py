"""ldvrl-bench suite pool: seeds of one setting pooled across suite records, by hand-counted episodes;
records flown under other rules, and runs missing or doubled, refused in one line."""

import json
from pathlib import Path

import pytest
from suite_rules import rules_with_main


@pytest.fixture(scope="module")
def tool():
    return rules_with_main("ldvrl_bench.evaluation.pooling", "pool")


def _episodes(pattern: str, run: str) -> list[dict]:
    """'s' a success, 'c' a collision, 'l' a loss; lengths 50 / 10 / 20, returns 30 / -1 / 5."""
    kinds = {"s": (50, 30.0, "success"), "c": (10, -1.0, "collision"), "l": (20, 5.0, "lost")}
    return [{"env_seed": 2 * k + 1, "length": kinds[p][0], "return": kinds[p][1], "outcome": kinds[p][2],
             "success": p == "s", "collision": p == "c", "lost": p == "l", "source": run}
            for k, p in enumerate(pattern)]


def _record(cells: dict[tuple[str, str], str], *, episodes: int = 4) -> dict:
    policies = list(dict.fromkeys(run for run, _ in cells))
    return {"results": {
        "suite": "generalisation", "split": "test", "seeds": [200], "episodes": episodes, "env_overrides": {},
        "conditions": [{"name": "as-trained"}, {"name": "mirrored"}], "policies": policies,
        "cells": [{"policy": run, "condition": cond, "episodes": _episodes(p, run),
                   "summary": {"success_rate": p.count("s") / len(p)}} for (run, cond), p in cells.items()]}}


def _write(path: Path, rec: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rec))
    return path


OLD = {("runs/a-s0", "as-trained"): "ssss", ("runs/a-s0", "mirrored"): "sscc",
       ("runs/a-s1", "as-trained"): "sscl", ("runs/a-s1", "mirrored"): "llll",
       ("runs/other", "as-trained"): "cccc", ("runs/other", "mirrored"): "cccc"}
NEW = {("runs/a-s2", "as-trained"): "slll", ("runs/a-s2", "mirrored"): "ssss"}


def test_three_seeds_pool_across_two_records(tool, tmp_path):
    a = _write(tmp_path / "old" / "suite.json", _record(OLD))
    b = _write(tmp_path / "new" / "suite.json", _record(NEW))
    out = tmp_path / "pooled"
    rc = tool.main(["--record", str(a), "--record", str(b), "--setting", "A=runs/a-s0,runs/a-s1,runs/a-s2",
                    "--n-boot", "200", "--out", str(out)])
    assert rc == 0
    rec = json.loads((out / "pooled.json").read_text())
    rows = {r["condition"]: r for r in rec["results"]["pooled"]}
    # as-trained: 4 + 2 + 1 successes of 12 episodes; mirrored: 2 + 0 + 4 of 12
    assert rows["as-trained"]["summary"]["success_rate"] == 7 / 12
    assert rows["as-trained"]["per_run_success"] == [1.0, 0.5, 0.25]
    assert rows["mirrored"]["summary"]["success_rate"] == 6 / 12
    assert rows["mirrored"]["summary"]["collision_rate"] == 2 / 12
    assert rows["mirrored"]["summary"]["lost_rate"] == 4 / 12
    assert rows["as-trained"]["summary"]["mean_length"] == (4 * 50 + 2 * 50 + 10 + 20 + 50 + 3 * 20) / 12
    assert rec["kind"] == "suite-pooled" and len(rec["config"]["records"][0]["sha256"]) == 64
    md = (out / "pooled.md").read_text()
    assert "| condition | A (3 runs) |" in md and "| as-trained | 0.58 [" in md and "(1.00, 0.50, 0.25) |" in md
    # never overwrites its own output
    assert tool.main(["--record", str(a), "--record", str(b), "--setting", "A=runs/a-s0,runs/a-s1,runs/a-s2",
                      "--out", str(out)]) == 2


@pytest.mark.parametrize(("new", "setting", "message"), [
    (_record(NEW, episodes=5), "A=runs/a-s0,runs/a-s2", "record 2 was flown with another episodes (5)"),
    (_record(NEW), "A=runs/a-s0,runs/a-s9", "run 'runs/a-s9' is in no record"),
    (_record({**NEW, ("runs/a-s1", "as-trained"): "ssss", ("runs/a-s1", "mirrored"): "ssss"}),
     "A=runs/a-s1,runs/a-s2", "run 'runs/a-s1' is in records [1, 2]"),
    (_record({("runs/a-s2", "as-trained"): "ssss"}), "A=runs/a-s0,runs/a-s2", "has no 'mirrored' cell"),
    (_record(NEW), "A=runs/a-s0", "two or more runs of one setting"),
    (_record(NEW), "A=runs/a-s0,runs/a-s2", "named in two --setting groups"),
])
def test_records_that_are_not_one_experiment_are_refused_in_one_line(tool, tmp_path, capsys, new, setting, message):
    a = _write(tmp_path / "old" / "suite.json", _record(OLD))
    b = _write(tmp_path / "new" / "suite.json", new)
    extra = ["--setting", "B=runs/a-s1,runs/a-s2"] if "two --setting" in message else []
    rc = tool.main(["--record", str(a), "--record", str(b), "--setting", setting, *extra, "--out",
                    str(tmp_path / "p")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and message in err and "\n" not in err and err.startswith("error: ")
    assert not (tmp_path / "p").exists()


def test_an_existing_pooled_file_needs_force_and_force_keeps_the_folders_other_files(tool, tmp_path, capsys):
    a = _write(tmp_path / "old" / "suite.json", _record(OLD))
    b = _write(tmp_path / "new" / "suite.json", _record(NEW))
    out = tmp_path / "pooled"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "pooled.json").write_text("an older pooling")
    argv = ["--record", str(a), "--record", str(b), "--setting", "A=runs/a-s0,runs/a-s1,runs/a-s2", "--n-boot",
            "200", "--out", str(out)]
    assert tool.main(argv) == 2
    assert capsys.readouterr().err == f"error: --out {out / 'pooled.json'} exists; pass --force to replace it\n"
    assert (out / "pooled.json").read_text() == "an older pooling" and not (out / "pooled.md").exists()
    assert tool.main([*argv, "--force"]) == 0
    assert json.loads((out / "pooled.json").read_text())["kind"] == "suite-pooled"
    assert sorted(x.name for x in out.iterdir()) == ["notes.txt", "pooled.json", "pooled.md"]
    assert (out / "notes.txt").read_text() == "mine"
