"""The study spec: what parses, and every way a spec is refused in one message naming the bad key or value."""

import pytest
from conftest import TOY_SPEC

from ldvrl_bench.studies import SPECS_DIR
from ldvrl_bench.studies.spec import load_spec, parse_spec


def test_the_toy_spec_expands_to_its_trials_with_merged_options():
    spec = parse_spec(TOY_SPEC)
    assert spec.trial_names() == ["a-s0", "a-s1", "b-s0", "servo"]
    b = spec.variants[1]
    # the variant's --set strings come after the base's, so a variant's value wins a colliding field
    assert b.options["agent_set"] == ("learning_starts=30", "buffer_size=300", "batch_size=8",
                                      "network.fc_dims=[16]", "learning_rate=0.01")
    assert b.options["env"] == "toy" and b.options["episodes"] == 2 and b.seeds == (0,)
    assert spec.validate.split == "validation" and spec.test is not None and spec.test.split == "test3"
    assert spec.select_metric == "success_rate"


def test_a_budget_overrides_episodes_seeds_and_judging():
    spec = parse_spec(TOY_SPEC).with_budget("tiny")
    assert spec.trial_names() == ["a-s5", "b-s5", "servo"] and spec.train["episodes"] == 1
    assert [v.options["episodes"] for v in spec.variants] == [1, 1]  # what the trials train for
    assert spec.validate.episodes == 3 and spec.test is not None and spec.test.episodes == 3  # not overridden
    quick = load_spec(SPECS_DIR / "table2.toml").with_budget("quick")
    assert {v.options["episodes"] for v in quick.variants} == {10} and quick.validate.episodes == 5
    assert parse_spec(TOY_SPEC).with_budget(None).trial_names() == ["a-s0", "a-s1", "b-s0", "servo"]
    with pytest.raises(ValueError, match=r"--budget 'full' is not a budget of study 'toy': choose one of \['tiny'\]"):
        parse_spec(TOY_SPEC).with_budget("full")


@pytest.mark.parametrize(("edit", "says"), [
    (("[validate]\nsplit = \"validation\"", "[validate]\nsplit = \"test3\""),
     "[validate].split 'test3' is not a validation split"),
    (("[test]\nsplit = \"test3\"", "[test]\nsplit = \"validation2\""),
     "[test].split 'validation2' is not a test split"),
    (("metric = \"success_rate\"", "metric = \"success_rate\"\nsplit = \"test3\""),
     "[select].split 'test3' must be the [validate] split"),
    (("seeds = [0, 1]", "seeds = [0, 0]"), "variants[0].seeds names a seed twice"),
    (("seeds = [0, 1]", "seeds = []"), "variants[0].seeds must be a non-empty list of seeds"),
    (("conditions = [\"as-trained\"]", "conditions = [\"on-mars\"]"), "unknown ['on-mars']"),
    (("episodes = 3\n[select]", "episodes = 0\n[select]"), "[validate].episodes must be in 1-10000, got 0"),
    (("name = \"b\"", "name = \"a\"\nseeds = [1]\n[[variants]]\nname = \"c\""),
     "trial name(s) ['a-s1'] declared twice"),
    (("agent_set = [\"learning_rate=0.01\"]", "agent_set = [\"batch_size=0\"]"), "variant 'b'"),
    (("policy = \"servo\"", "policy = \"psychic\""), "models[0].policy 'psychic'"),
    (("format = 1", "format = 2"), "format must be 1, got 2"),
    (("[train]", "[trian]"), "unknown key(s) ['trian']"),
    (("metric = \"success_rate\"", "metric = \"accuracy\""), "[select].metric 'accuracy'"),
])
def test_a_bad_spec_is_refused_naming_what_is_wrong(edit, says):
    old, new = edit
    assert old in TOY_SPEC
    with pytest.raises(ValueError) as e:
        parse_spec(TOY_SPEC.replace(old, new, 1), where="toy.toml")
    assert says in str(e.value) and "toy.toml" in str(e.value)


def test_every_shipped_spec_parses_and_each_seals_a_fresh_test_split():
    specs = [load_spec(f) for f in sorted(SPECS_DIR.glob("*.toml"))]
    assert {s.name for s in specs} >= {"table2"}
    splits = [s.test.split for s in specs if s.test is not None]
    # test and test2 have judged earlier models (docs/generalisation.md): a new candidate needs a fresh split,
    # and no two shipped studies share one
    assert not {"test", "test2"} & set(splits) and len(splits) == len(set(splits))
