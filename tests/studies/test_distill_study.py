"""A study of distillation variants (``recipe = "distill"``) with a reference model flown beside: the spec's
recipe rules, the trials it makes, and the protocol end to end on the toy task (the reference never chosen, on
the test read beside the chosen candidate, the ledger holding the candidate alone)."""

import pytest
from conftest import TOY_SPEC
from toy_teacher import toy_teacher

from ldvrl_bench.studies.executor import SerialExecutor
from ldvrl_bench.studies.ledger import Ledger
from ldvrl_bench.studies.report import write_report
from ldvrl_bench.studies.spec import parse_spec
from ldvrl_bench.studies.store import Store
from ldvrl_bench.studies.study import candidates, run_study
from ldvrl_bench.studies.trials import tasks_of


def distill_spec(teacher) -> str:
    return f"""
format = 1
name = "toy-distill"
[train]
recipe = "distill"
distill_set = ["teacher={teacher}", "rounds=1", "episodes_per_round=2", "epochs=1"]
[[variants]]
name = "plain"
seeds = [0]
[[variants]]
name = "slow"
distill_set = ["learning_rate=0.00001", "rounds=0"]
seeds = [1]
[[models]]
name = "teacher"
model = "{teacher}"
reference = true
[validate]
split = "validation"
episodes = 2
[test]
split = "test3"
episodes = 2
[budgets.tiny]
distill_set = ["episodes_per_round=1"]
"""


@pytest.fixture()
def teacher(tmp_path):
    (tmp_path / "t").mkdir()
    return toy_teacher(tmp_path / "t")


def test_distill_variants_merge_their_settings_after_the_base_and_the_budget_after_both(teacher, tmp_path):
    spec = parse_spec(distill_spec(teacher))
    slow = spec.variants[1]
    assert slow.options["distill_set"][-2:] == ("learning_rate=0.00001", "rounds=0")  # after the base's rounds=1
    tasks = {t["name"]: t for t in tasks_of(spec, tmp_path)}
    assert tasks["slow-s1"]["kind"] == "distill" and tasks["slow-s1"]["options"]["seed"] == 1
    assert tasks["teacher"]["kind"] == "model"
    tiny = spec.with_budget("tiny")
    assert tiny.variants[1].options["distill_set"][-1] == "episodes_per_round=1"


@pytest.mark.parametrize(("edit", "says"), [
    (('recipe = "distill"', 'recipe = "distill"\nepisodes = 5'), "['episodes'] are not options of recipe 'distill'"),
    (('recipe = "distill"', 'recipe = "evolve"'), "recipe 'evolve': choose one of ['rl', 'distill']"),
    (("rounds=0", "rounds=-2"), "variant 'slow': distill rounds=-2 is invalid"),
    (("reference = true", "reference = 1"), "models[0].reference must be true or false"),
])
def test_a_bad_distill_spec_is_refused_by_name(teacher, edit, says):
    text = distill_spec(teacher)
    assert edit[0] in text
    with pytest.raises(ValueError) as e:
        parse_spec(text.replace(edit[0], edit[1], 1))
    assert says in str(e.value)


def test_an_rl_variant_refuses_distill_settings():
    with pytest.raises(ValueError, match=r"\['distill_set'\] are not options of recipe 'rl'"):
        parse_spec(TOY_SPEC.replace('name = "b"', 'name = "b"\ndistill_set = ["rounds=1"]', 1))


def test_a_distill_study_chooses_among_students_and_flies_the_reference_beside_on_the_test_read(teacher, tmp_path):
    spec = parse_spec(distill_spec(teacher))
    st = run_study(spec, tmp_path / "s", executor=SerialExecutor(), log=False)
    assert st["counts"] == {"done": 3, "failed": 0, "pending": 0}
    store = Store(tmp_path / "s")
    assert [c["candidate"] for c in candidates(spec, store)] == ["plain", "slow"]  # the reference is no candidate
    test = st["test"]
    assert test["candidate"] == st["choice"]["chosen"] and test["candidate"] in ("plain", "slow")
    assert set(test["baselines"]) == {"teacher"}  # named as in the spec, flown on the same episodes
    chosen_trial = f"{test['candidate']}-s{0 if test['candidate'] == 'plain' else 1}"
    assert {c["policy"] for c in test["cells"]} == {"teacher", chosen_trial}  # named as the study names them
    assert set(test["trials"]) == {chosen_trial} and str(tmp_path) not in str(test["cells"])
    reads = Ledger(tmp_path / "s").entries()
    assert [e["candidate"] for e in reads] == [test["candidate"]]  # the reference spends no look
    rec = store.record(f"{test['candidate']}-s{0 if test['candidate'] == 'plain' else 1}")
    assert rec["training"]["rounds"] == (2 if test["candidate"] == "plain" else 1)
    write_report(spec, store, str(tmp_path / "s" / "spec.toml"))
    report = (tmp_path / "s" / "report.md").read_text()
    plain = store.record("plain-s0")["training"]
    # the rules are off in this spec: no label held or climbed, summed from the run's own rounds
    assert f"| plain-s0 | 2 | {plain['states']:,} | 0 / 0 | {plain['agreement_last_round']:.3f} |" in report
    assert "| slow-s1 | 1 |" in report  # rounds=0: round 0 alone


def test_the_report_sums_the_rules_changes_over_rounds_and_marks_runs_from_before_the_rules(tmp_path):
    from ldvrl_bench.studies.report import _rule_changes

    (tmp_path / "new").mkdir()
    (tmp_path / "new" / "rounds.jsonl").write_text('{"held": 155, "climbs": 2}\n{"held": 1061, "climbs": 0}\n')
    assert _rule_changes({"model": str(tmp_path / "new" / "model.pt")}) == "1,216 / 2"
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "rounds.jsonl").write_text('{"states": 10}\n')
    assert _rule_changes({"model": str(tmp_path / "old" / "model.pt")}) == "-"
    assert _rule_changes({"model": str(tmp_path / "gone" / "model.pt")}) == "-" and _rule_changes({}) == "-"
