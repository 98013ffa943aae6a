"""ldvrl-bench suite choose: the validation snapshot-choice rule (mean success, then lowest, then mean return) on
hand-made records whose order is worked out by hand; test-split and mismatched records refused in one line."""

import json

import pytest
from suite_rules import rules_with_main


@pytest.fixture(scope="module")
def tool():
    return rules_with_main("ldvrl_bench.evaluation.selection", "choose")


def _record(cells: dict[tuple[str, str], tuple[float, float]], *, split: str = "validation",
            episodes: int = 20) -> dict:
    """cells: (policy, condition) -> (success rate, mean return)."""
    conditions = list(dict.fromkeys(cond for _, cond in cells))
    return {"suite": "generalisation", "split": split, "seeds": [100], "episodes": episodes, "env_overrides": {},
            "conditions": [{"name": c} for c in conditions],
            "cells": [{"policy": p, "condition": c, "summary": {"success_rate": s, "mean_return": r}}
                      for (p, c), (s, r) in cells.items()]}


# a, b and c all average 0.75 over the three conditions; a's lowest is 0.50, b's and c's 0.60; b's mean return
# (20 + 20 + 20) / 3 = 20 beats c's (10 + 10 + 13) / 3 = 11; d averages 0.80 with a lowest of 0.40: d first.
FIRST = _record({("a", "as-trained"): (1.00, 30.0), ("a", "mirrored"): (0.75, 20.0),
                 ("b", "as-trained"): (0.90, 20.0), ("b", "mirrored"): (0.75, 20.0),
                 ("c", "as-trained"): (0.90, 10.0), ("c", "mirrored"): (0.75, 10.0),
                 ("d", "as-trained"): (1.00, 0.0), ("d", "mirrored"): (1.00, 0.0)})
LATER = _record({("a", "speed-1.0"): (0.50, 10.0), ("b", "speed-1.0"): (0.60, 20.0),
                 ("c", "speed-1.0"): (0.60, 13.0), ("d", "speed-1.0"): (0.40, 0.0)})


def test_the_rule_orders_by_mean_then_lowest_then_return_across_records(tool):
    conditions, rows = tool.score_table([FIRST, LATER])
    assert conditions == ["as-trained", "mirrored", "speed-1.0"]
    assert [r["policy"] for r in rows] == ["d", "b", "c", "a"]
    assert rows[0]["mean"] == pytest.approx(0.80) and rows[0]["lowest"] == 0.40
    assert rows[1]["mean"] == pytest.approx(0.75) and rows[1]["lowest"] == 0.60
    assert rows[1]["mean_return"] == pytest.approx(20.0) and rows[2]["mean_return"] == pytest.approx(11.0)
    assert rows[3]["success"] == {"as-trained": 1.00, "mirrored": 0.75, "speed-1.0": 0.50}
    # without the later condition a leads: (1.00 + 0.75) / 2 = 0.875 > b's and c's 0.825, under d's 1.00
    assert [r["policy"] for r in tool.score_table([FIRST])[1]] == ["d", "a", "b", "c"]
    # another run's snapshots on the same conditions join the table: e (0.85) ranks under d (1.00), over a
    other = _record({("e", "as-trained"): (0.90, 5.0), ("e", "mirrored"): (0.80, 5.0)})
    assert [r["policy"] for r in tool.score_table([FIRST, other])[1]] == ["d", "a", "e", "b", "c"]


@pytest.mark.parametrize("records, message", [
    ([], "give at least one --record"),
    ([{**FIRST, "cells": []}], "the records hold no cells: fly some snapshots first"),
    ([_record({("a", "as-trained"): (1.0, 1.0)}, split="test")],
     "record 1 was flown on the 'test' split: choose on validation seeds only, ['validation', 'validation2', "
     "'validation3', 'validation4', 'validation5', 'validation6'] (choosing on the test seeds would tune on them)"),
    ([FIRST, _record({("a", "speed-1.0"): (0.5, 1.0)}, split="test2")],
     "record 2 was flown on the 'test2' split: choose on validation seeds only"),
    ([FIRST, _record({("a", "speed-1.0"): (0.5, 1.0)}, episodes=50)],
     "record 2 was flown with another episodes (50) than record 1 (20)"),
    ([FIRST, _record({("a", "mirrored"): (0.5, 1.0)})], "a on 'mirrored' is in record 2 and an earlier one"),
    ([FIRST, _record({("a", "speed-1.0"): (0.5, 1.0)})], "b lacks condition(s) ['speed-1.0']"),
])
def test_records_that_cannot_be_read_side_by_side_are_refused(tool, records, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")
                       .replace("]", r"\]")):
        tool.score_table(records)


def test_main_prints_the_table_writes_the_choice_and_refuses_an_existing_out(tool, tmp_path, capsys):
    paths = []
    for k, rec in enumerate([FIRST, LATER]):
        paths.append(tmp_path / f"r{k}.json")
        paths[-1].write_text(json.dumps({"results": rec}))
    out = tmp_path / "choice.json"
    assert tool.main(["--record", str(paths[0]), "--record", str(paths[1]), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| **d** (chosen) | 0.800 | 0.40 | 0.0 | 1.00 | 1.00 | 0.40 |" in printed
    assert printed.strip().endswith("chosen: d")
    saved = json.loads(out.read_text())
    assert saved["kind"] == "snapshot-choice" and saved["results"]["chosen"] == "d"
    assert [r["path"] for r in saved["config"]["records"]] == [str(p) for p in paths]
    # an existing --out is left as it is, and a file that is not a suite record is named
    assert tool.main(["--record", str(paths[0]), "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"error: --out {out} exists; pass --force to replace it\n"
    assert tool.main(["--record", str(paths[0]), "--out", str(out), "--force"]) == 0
    capsys.readouterr()
    assert [r["path"] for r in json.loads(out.read_text())["config"]["records"]] == [str(paths[0])]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"results": {"cells": []}}))
    assert tool.main(["--record", str(bad)]) == 2
    assert capsys.readouterr().err == f"error: {bad} is not a suite record (no cells, conditions or split)\n"
