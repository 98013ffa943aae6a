"""THE seed rules: exact env seeds, train/eval disjointness, and the --seeds syntax."""

import pytest

from ldvrl_runtime.seeds import eval_env_seed, eval_env_seeds, parse_seeds, train_env_seed


def test_env_seeds_exact_values():
    # train: 2 * (seed * 1_000_003 + k); eval: the same + 1
    assert train_env_seed(0, 0) == 0
    assert train_env_seed(0, 7) == 14
    assert train_env_seed(2, 3) == 2 * (2_000_006 + 3) == 4_000_018
    assert eval_env_seed(0, 0) == 1
    assert eval_env_seed(1, 4) == 2 * (1_000_003 + 4) + 1 == 2_000_015


def test_eval_env_seeds_are_seed_major():
    assert eval_env_seeds([0, 1], 2) == [1, 3, 2_000_007, 2_000_009]


def test_training_never_uses_an_evaluation_seed():
    train = {train_env_seed(s, k) for s in range(4) for k in range(2000)}
    evals = {eval_env_seed(s, k) for s in range(4) for k in range(2000)}
    assert all(x % 2 == 0 for x in train) and all(x % 2 == 1 for x in evals)
    assert not train & evals


@pytest.mark.parametrize(("text", "want"), [("3", [3]), ("0,2", [0, 2]), ("3-5", [3, 4, 5]),
                                            ("0-1, 4", [0, 1, 4]), ("2-2", [2])])
def test_parse_seeds(text, want):
    assert parse_seeds(text) == want


@pytest.mark.parametrize(("text", "message"), [
    ("5-1", "--seeds range '5-1' is reversed: write it low-high, e.g. 1-5"),
    ("a", "--seeds must be integers like 0,1,2 or 0-4, got 'a'"),
    ("-3", "--seeds must be non-negative integers like 0,1,2 or 0-4, got '-3'"),
    ("", "--seeds must be non-negative integers like 0,1,2 or 0-4, got ''"),
])
def test_parse_seeds_errors_name_the_text(text, message):
    with pytest.raises(ValueError) as e:
        parse_seeds(text)
    assert str(e.value) == message


@pytest.mark.parametrize(("text", "message"), [
    ("0-3,2", "--seeds names seed 2 twice in '0-3,2': each seed once"),
    ("4,4", "--seeds names seed 4 twice in '4,4': each seed once"),
    ("1,,2", "--seeds has an empty part in '1,,2': write seeds like 0,1,2 or 0-4"),
    ("1,", "--seeds has an empty part in '1,': write seeds like 0,1,2 or 0-4"),
    ("0-10000", "--seeds '0-10000' names 10,001 seeds; at most 10,000"),
    ("0-99999999999999", "--seeds seed 99999999999999 is too large: seeds go up to 4611672183410, "
                         "got '0-99999999999999'"),
])
def test_duplicate_empty_and_unbounded_seeds_are_refused(text, message):
    with pytest.raises(ValueError) as e:
        parse_seeds(text)
    assert str(e.value) == message


def test_the_bounds_themselves_are_accepted():
    assert len(parse_seeds("0-9999")) == 10_000  # exactly MAX_SEEDS
    assert parse_seeds("4611672183410") == [4611672183410]  # exactly MAX_SEED
    assert parse_seeds("5,3-4") == [5, 3, 4]  # the order written, not sorted
