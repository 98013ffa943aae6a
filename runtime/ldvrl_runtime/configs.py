"""THE dict round trip of the project's frozen config dataclasses, and type checks for user overrides.

One rule for every config (``FrameSpec``, ``EnvConfig``, ``NetworkConfig``, ``RunConfig``, the agent
configs): ``config_from_dict(cls, d)``

* rejects unknown keys, naming them and the valid ones (a typo must not be dropped silently);
* gives missing keys their defaults (a run file written before a field existed still loads);
* rebuilds nested config dataclasses and tuples from their JSON form (lists), following the
  field annotations; the dataclass's own ``__post_init__`` then validates values.

``check_value(cls, name, value)`` type-checks one value against a field's annotation before the
config is built, so ``--set learning_rate=abc`` says "learning_rate must be a float, got 'abc'"
instead of a comparison error from deep inside validation.

The resource bounds of user values: ``check_threads`` (a thread count, at most
:data:`THREADS_PER_CPU` per usable CPU) and ``check_range`` (a count whose memory or time grows with it,
such as ``--n-boot`` or a replay ``buffer_size``): a value that would hang the machine or exhaust its
memory is refused by name before any work.
"""

from __future__ import annotations

import dataclasses
import numbers
import types
import typing
from typing import Any, TypeVar, Union

from ldvrl_runtime.provenance import usable_cpus

__all__ = ["THREADS_PER_CPU", "check_range", "check_threads", "check_value", "config_from_dict", "config_to_dict"]

#: Most threads a ``--threads`` may ask for per usable CPU: more only adds contention (and thousands hang).
THREADS_PER_CPU = 4

T = TypeVar("T")


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A config dataclass as plain JSON-able data (nested dataclasses as dicts, tuples kept)."""
    return dataclasses.asdict(cfg)


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def config_from_dict(cls: type[T], d: Any, *, what: str | None = None) -> T:
    """Build ``cls`` (a dataclass) from ``d`` by the rule above.

    Raises:
        ValueError: ``d`` is not a dict, has unknown keys, or a value has the wrong type.
    """
    name = what or cls.__name__
    if not isinstance(d, dict):
        raise ValueError(f"{name}: expected a dict of fields, got {type(d).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise ValueError(f"{name}: unknown field(s) {unknown}; valid fields: {sorted(fields)}")
    hints = _hints(cls)
    kwargs = {k: _convert(v, hints[k], f"{name}.{k}") for k, v in d.items()}
    return cls(**kwargs)


def check_value(cls: type, field_name: str, value: Any) -> Any:
    """``value`` converted to the annotated type of ``cls.field_name`` (lists -> tuples, int -> float).

    Raises:
        ValueError: unknown field (naming the valid ones) or a value of the wrong type.
    """
    fields = {f.name for f in dataclasses.fields(cls) if f.init}
    if field_name not in fields:
        raise ValueError(f"{cls.__name__}: unknown field {field_name!r}; valid fields: {sorted(fields)}")
    return _convert(value, _hints(cls)[field_name], f"{cls.__name__}.{field_name}")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, where: str) -> Any:
    """``value`` as an instance of annotation ``tp``; ValueError naming ``where`` if it cannot be."""
    if tp is Any:
        return value
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(value, a, where)
            except ValueError:
                continue
        raise ValueError(f"{where} must be {' or '.join(_type_name(a) for a in args)}, got {value!r}")
    if origin is typing.Literal:
        if value in args:
            return value
        raise ValueError(f"{where} must be one of {list(args)}, got {value!r}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise ValueError(f"{where} must have {len(args)} items, got {len(value)}: {value!r}")
        if not args:
            return tuple(value)
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin in (list,):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where} must be a list, got {value!r}")
        return [_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value)] if args else list(value)
    if origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{where} must be a dict, got {value!r}")
        return dict(value)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        return config_from_dict(tp, value, what=where)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ValueError(f"{where} must be true or false, got {value!r}")
    if tp is int:
        if isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return int(value)
        raise ValueError(f"{where} must be an integer, got {value!r}")
    if tp is float:
        if isinstance(value, numbers.Real) and not isinstance(value, bool):
            return float(value)
        raise ValueError(f"{where} must be a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ValueError(f"{where} must be a string, got {value!r}")
    return value  # other annotations (protocols, callables): the dataclass validates them itself


def check_threads(n: Any, option: str = "--threads", cpus: int | None = None) -> int:
    """``n`` as an int in [1, THREADS_PER_CPU x usable CPUs]; ValueError naming ``option`` and the range."""
    if cpus is None:
        cpus = usable_cpus()
    return check_range(n, option, 1, THREADS_PER_CPU * cpus, f"{THREADS_PER_CPU} per usable CPU, {cpus} here")


def check_range(value: Any, option: str, low: int, high: int, why: str | None = None) -> int:
    """``value`` as an int in [low, high]; ValueError naming ``option``, the value and the range (and why)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{option} must be an integer in [{low}, {high}], got {value!r}")
    if not low <= int(value) <= high:
        tail = f" ({why})" if why else ""
        raise ValueError(f"{option} must be an integer in [{low:,}, {high:,}]{tail}, got {int(value):,}")
    return int(value)
