"""THE config dict rule: unknown keys refused by name, defaults for missing ones, nested types rebuilt."""

from dataclasses import dataclass, field
from typing import Literal

import pytest

from ldvrl_runtime.configs import check_value, config_from_dict, config_to_dict


@dataclass(frozen=True)
class Inner:
    gain: float = 1.0
    name: str = "a"


@dataclass(frozen=True)
class Outer:
    steps: int = 10
    rate: float = 0.5
    flag: bool = False
    size: tuple[int, int] = (2, 3)
    widths: tuple[int, ...] = (8,)
    seed: int | None = 0
    mode: Literal["x", "y"] = "x"
    inner: Inner = field(default_factory=Inner)

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"Outer.steps must be >= 1, got {self.steps}")


def test_empty_dict_gives_the_defaults():
    assert config_from_dict(Outer, {}) == Outer()


def test_missing_keys_take_their_defaults():
    cfg = config_from_dict(Outer, {"steps": 7})
    assert cfg == Outer(steps=7)


def test_unknown_key_is_named_with_the_valid_ones():
    with pytest.raises(ValueError) as e:
        config_from_dict(Outer, {"stpes": 3, "rate": 0.1})
    assert str(e.value) == ("Outer: unknown field(s) ['stpes']; valid fields: "
                            "['flag', 'inner', 'mode', 'rate', 'seed', 'size', 'steps', 'widths']")


def test_unknown_key_in_a_nested_config_names_its_path():
    with pytest.raises(ValueError) as e:
        config_from_dict(Outer, {"inner": {"gian": 2}})
    assert str(e.value) == "Outer.inner: unknown field(s) ['gian']; valid fields: ['gain', 'name']"


def test_round_trip_through_json_form_rebuilds_tuples_and_nested_dataclasses():
    cfg = Outer(steps=3, rate=0.25, flag=True, size=(4, 5), widths=(1, 2, 3), seed=None, mode="y",
                inner=Inner(2.0, "b"))
    d = config_to_dict(cfg)
    assert d["inner"] == {"gain": 2.0, "name": "b"}
    json_form = {**d, "size": [4, 5], "widths": [1, 2, 3]}  # what json.loads gives back
    back = config_from_dict(Outer, json_form)
    assert back == cfg
    assert type(back.size) is tuple and type(back.widths) is tuple and type(back.inner) is Inner


def test_nested_dataclass_instance_is_kept():
    inner = Inner(3.0)
    assert config_from_dict(Outer, {"inner": inner}).inner is inner


def test_int_is_accepted_for_float_and_becomes_float():
    cfg = config_from_dict(Outer, {"rate": 2, "inner": {"gain": 3}})
    assert cfg.rate == 2.0 and type(cfg.rate) is float
    assert type(cfg.inner.gain) is float


@pytest.mark.parametrize("value", [True, False])
def test_bool_is_refused_for_int_and_float(value):
    with pytest.raises(ValueError, match=f"^Outer.steps must be an integer, got {value}$"):
        config_from_dict(Outer, {"steps": value})
    with pytest.raises(ValueError, match=f"^Outer.rate must be a number, got {value}$"):
        config_from_dict(Outer, {"rate": value})


@pytest.mark.parametrize(("key", "value", "message"), [
    ("steps", 1.5, "Outer.steps must be an integer, got 1.5"),
    ("steps", "3", "Outer.steps must be an integer, got '3'"),
    ("rate", "abc", "Outer.rate must be a number, got 'abc'"),
    ("flag", 1, "Outer.flag must be true or false, got 1"),
    ("flag", "yes", "Outer.flag must be true or false, got 'yes'"),
    ("size", 4, "Outer.size must be a list, got 4"),
    ("size", [1, 2, 3], "Outer.size must have 2 items, got 3: [1, 2, 3]"),
    ("size", [1, "b"], "Outer.size[1] must be an integer, got 'b'"),
    ("widths", [1, 2.5], "Outer.widths[1] must be an integer, got 2.5"),
    ("seed", "x", "Outer.seed must be int or NoneType, got 'x'"),
    ("mode", "z", "Outer.mode must be one of ['x', 'y'], got 'z'"),
    ("inner", 5, "Outer.inner: expected a dict of fields, got int"),
    ("inner", {"name": 3}, "Outer.inner.name must be a string, got 3"),
])
def test_wrong_types_name_the_field_and_the_value(key, value, message):
    with pytest.raises(ValueError) as e:
        config_from_dict(Outer, {key: value})
    assert str(e.value) == message


def test_optional_accepts_none_and_the_type():
    assert config_from_dict(Outer, {"seed": None}).seed is None
    assert config_from_dict(Outer, {"seed": 5}).seed == 5


def test_not_a_dict_is_refused():
    with pytest.raises(ValueError, match=r"^Outer: expected a dict of fields, got list$"):
        config_from_dict(Outer, [1, 2])


def test_the_dataclass_still_validates_values():
    with pytest.raises(ValueError, match="Outer.steps must be >= 1, got 0"):
        config_from_dict(Outer, {"steps": 0})


def test_check_value_converts_like_the_dict_rule():
    assert check_value(Outer, "rate", 3) == 3.0 and type(check_value(Outer, "rate", 3)) is float
    assert check_value(Outer, "size", [7, 8]) == (7, 8)
    assert check_value(Outer, "seed", None) is None
    with pytest.raises(ValueError, match=r"^Outer.rate must be a number, got 'abc'$"):
        check_value(Outer, "rate", "abc")


def test_check_value_names_an_unknown_field_and_the_valid_ones():
    with pytest.raises(ValueError) as e:
        check_value(Inner, "gian", 1.0)
    assert str(e.value) == "Inner: unknown field 'gian'; valid fields: ['gain', 'name']"
