"""THE study spec: a study declared, not scripted (``ldvrl-bench study run SPEC.toml``).

A spec is a small, versioned TOML file (``format = 1``) that names

* its **trials**: training variants x seeds (each variant a set of ``ldvrl-bench train`` options over the
  study's base ``[train]`` options, or with ``recipe = "distill"`` a set of ``ldvrl-bench agent distill``
  settings, ``distill_set``), and/or evaluation-only candidates (a model file or a baseline policy; a model with
  ``reference = true`` and every baseline is flown beside the candidates, never chosen);
* how every trial is **judged** on a validation split (``[validate]``: suite conditions and episodes);
* its **selection rule** (``[select]``: the validation metric that picks one candidate);
* its **sealed test split** (``[test]``): read once, for the chosen candidate only (the ledger enforces it);
* its **report** (``[report]``: the table's metrics, the figure, the paper's numbers to put beside ours);
* optional **budgets** (``[budgets.NAME]``): named overrides (episodes, seeds) such as ``quick``.

Example (``ldvrl_bench/studies/specs/table2.toml`` is a whole one)::

    format = 1
    name = "table2"
    [train]
    preset = "tuned"
    episodes = 150
    [[variants]]
    name = "band-50"
    env_set = ["reward.center_band_fraction=0.5"]
    seeds = [0, 1, 2]
    [validate]
    split = "validation"
    conditions = ["as-trained"]
    episodes = 20
    [select]
    metric = "success_rate"
    [test]
    split = "test2"
    episodes = 50

Every field is checked when the spec is read (:func:`load_spec`): an unknown key, a value of the wrong type,
a selection on a test split or a test on a validation split is one ValueError naming it. Configs are frozen.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import tomllib

from ldvrl_bench.evaluation.suite import CONDITIONS, SEED_SETS, TEST_SPLITS, VALIDATION_SPLITS
from ldvrl_bench.runs.config import new_run_configs
from ldvrl_bench.training.distill import distill_config

SPEC_FORMAT = 1
#: The validation metrics a selection rule may maximise (suite summary fields, pooled over a trial's conditions).
METRICS = ("success_rate", "mean_length", "mean_return")
#: Training options a variant or ``[train]`` may set: the keyword arguments of ``runs.config.new_run_configs``.
TRAIN_OPTIONS = ("algo", "encoder", "input_kind", "preset", "episodes", "env", "env_set", "env_preset", "agent_set",
                 "precision", "checkpoint_every", "recipe", "distill_set")
#: How a variant's model is made: "rl" (``ldvrl-bench train``: the options above) or "distill" (``ldvrl-bench
#: agent distill``: ``distill_set`` overrides of ``training.distill.DistillConfig``, the seed its ``seed``).
RECIPES = ("rl", "distill")
#: The options each recipe reads (a variant setting another recipe's option is refused by name).
RECIPE_OPTIONS = {"rl": tuple(o for o in TRAIN_OPTIONS if o not in ("recipe", "distill_set")),
                  "distill": ("recipe", "distill_set")}
BASELINES = ("servo", "random")


def _check_keys(where: str, table: dict[str, Any], allowed: tuple[str, ...]) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}: valid keys are {list(allowed)}")


def _typed(where: str, value: Any, kind: type | tuple[type, ...], what: str) -> Any:
    if isinstance(value, bool) and kind is not bool and bool not in (kind if isinstance(kind, tuple) else (kind,)):
        raise ValueError(f"{where} must be {what}, got {value!r}")
    if not isinstance(value, kind):
        raise ValueError(f"{where} must be {what}, got {value!r}")
    return value


def _str_list(where: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{where} must be a list of strings, got {value!r}")
    return tuple(value)


def _seeds(where: str, value: Any) -> tuple[int, ...]:
    if not isinstance(value, list) or not value or \
            not all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**31 for v in value):
        raise ValueError(f"{where} must be a non-empty list of seeds (integers 0 <= s < 2^31), got {value!r}")
    if len(set(value)) != len(value):
        raise ValueError(f"{where} names a seed twice: {value!r}")
    return tuple(value)


def _name(where: str, value: Any) -> str:
    if not isinstance(value, str) or not value or not all(c.isalnum() or c in "-_.+" for c in value) \
            or value.startswith("."):
        raise ValueError(f"{where} must be a name of letters, digits and - _ . +, got {value!r}")
    return value


@dataclass(frozen=True)
class Variant:
    """One training setting: ``ldvrl-bench train`` options over the study's ``[train]`` base, flown per seed."""

    name: str
    options: dict[str, Any]
    """``new_run_configs`` keyword arguments (lists of ``--set`` / ``--env-set`` strings appended to the base's)"""
    seeds: tuple[int, ...]


@dataclass(frozen=True)
class Candidate:
    """An evaluation-only trial: a model file (repo-relative or absolute) or a baseline policy."""

    name: str
    model: str | None = None
    policy: str | None = None
    reference: bool = False
    """a model flown beside the chosen candidate (on validation and on the test read), never chosen itself: what
    the study's candidates are measured against (a baseline policy always is one)"""


@dataclass(frozen=True)
class Judging:
    """How a split judges a trial: the suite's conditions on that seed set, ``episodes`` per condition."""

    split: str
    conditions: tuple[str, ...] = ("as-trained",)
    episodes: int = 20


@dataclass(frozen=True)
class StudySpec:
    """A whole study, as read from its TOML file (:func:`load_spec`)."""

    name: str
    description: str
    train: dict[str, Any]
    variants: tuple[Variant, ...]
    candidates: tuple[Candidate, ...]
    validate: Judging
    select_metric: str
    test: Judging | None
    report: dict[str, Any] = field(default_factory=dict)
    budgets: dict[str, dict[str, Any]] = field(default_factory=dict)
    source: str = ""
    """the spec file's text (hashed into the study's identity)"""

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.source.encode()).hexdigest()

    def trial_names(self) -> list[str]:
        return [f"{v.name}-s{s}" for v in self.variants for s in v.seeds] + [c.name for c in self.candidates]

    def with_budget(self, budget: str | None) -> StudySpec:
        """This spec under the named budget's overrides (``[budgets.NAME]``: ``episodes`` (RL variants),
        ``distill_set`` (distillation variants' settings), ``seeds``, ``validate_episodes``, ``test_episodes``,
        and ``test = false``: a smoke budget that never reads the
        sealed split, whose one look is kept for a real candidate); None keeps it as written."""
        if budget is None:
            return self
        if budget not in self.budgets:
            raise ValueError(f"--budget {budget!r} is not a budget of study {self.name!r}: "
                             f"choose one of {sorted(self.budgets) or ['(none declared)']}")
        b = self.budgets[budget]
        episodes = {"episodes": b["episodes"]} if "episodes" in b else {}
        train = dict(self.train, **episodes) if self.train.get("recipe", "rl") == "rl" else dict(self.train)

        def budgeted(options: dict[str, Any]) -> dict[str, Any]:
            if options.get("recipe", "rl") == "distill":  # its budget is distill settings, later ones winning
                return {**options,
                        "distill_set": tuple(options.get("distill_set", ())) + tuple(b.get("distill_set", ()))}
            return {**options, **episodes}

        variants = tuple(replace(v, options=budgeted(v.options),
                                 seeds=tuple(b["seeds"]) if "seeds" in b else v.seeds) for v in self.variants)
        validate = replace(self.validate, episodes=b.get("validate_episodes", self.validate.episodes))
        test = None if self.test is None or not b.get("test", True) else \
            replace(self.test, episodes=b.get("test_episodes", self.test.episodes))
        return replace(self, train=train, variants=variants, validate=validate, test=test)


def _judging(where: str, table: Any, splits: tuple[str, ...], role: str) -> Judging:
    if not isinstance(table, dict):
        raise ValueError(f"{where} must be a table")
    _check_keys(where, table, ("split", "conditions", "episodes"))
    split = table.get("split")
    if split not in splits:
        raise ValueError(f"{where}.split {split!r} is not a {role} split: choose one of {list(splits)}")
    conditions = _str_list(f"{where}.conditions", table.get("conditions", ["as-trained"]))
    unknown = [c for c in conditions if c not in CONDITIONS]
    if unknown or not conditions:
        raise ValueError(f"{where}.conditions: unknown {unknown or 'empty list'}: choose from {list(CONDITIONS)}")
    episodes = _typed(f"{where}.episodes", table.get("episodes", 20), int, "an integer")
    if not 1 <= episodes <= 10_000:
        raise ValueError(f"{where}.episodes must be in 1-10000, got {episodes}")
    return Judging(split, conditions, episodes)


def _train_options(where: str, table: Any) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ValueError(f"{where} must be a table")
    _check_keys(where, table, TRAIN_OPTIONS + (("name", "seeds") if where.startswith("variants") else ()))
    out = {k: v for k, v in table.items() if k not in ("name", "seeds")}
    for key in ("env_set", "agent_set", "distill_set"):
        if key in out:
            out[key] = _str_list(f"{where}.{key}", out[key])
    return out


def parse_spec(text: str, where: str = "spec") -> StudySpec:
    """The study of TOML ``text``; ValueError naming ``where`` and the bad key or value."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{where} is not valid TOML: {e}") from None
    _check_keys(where, doc, ("format", "name", "description", "train", "variants", "models", "validate", "select",
                             "test", "report", "budgets"))
    if doc.get("format") != SPEC_FORMAT:
        raise ValueError(f"{where}: format must be {SPEC_FORMAT}, got {doc.get('format')!r}")
    name = _name(f"{where}: name", doc.get("name"))
    train = _train_options(f"{where}: [train]", doc.get("train", {}))
    variants = []
    for k, v in enumerate(doc.get("variants", [])):
        here = f"{where}: variants[{k}]"
        opts = _train_options(f"variants[{k}]", v)
        merged = dict(train)
        for key, value in opts.items():
            merged[key] = tuple(merged.get(key, ())) + value if key in ("env_set", "agent_set", "distill_set") \
                else value
        recipe = merged.get("recipe", "rl")
        if recipe not in RECIPES:
            raise ValueError(f"{here}.recipe {recipe!r}: choose one of {list(RECIPES)}")
        foreign = sorted(set(merged) - set(RECIPE_OPTIONS[recipe]))
        if foreign:
            raise ValueError(f"{here}: {foreign} are not options of recipe {recipe!r} (it reads "
                             f"{list(RECIPE_OPTIONS[recipe])})")
        variants.append(Variant(_name(f"{here}.name", v.get("name")), merged, _seeds(f"{here}.seeds", v.get("seeds"))))
    candidates = []
    for k, m in enumerate(doc.get("models", [])):
        here = f"{where}: models[{k}]"
        if not isinstance(m, dict):
            raise ValueError(f"{here} must be a table")
        _check_keys(here, m, ("name", "model", "policy", "reference"))
        if not isinstance(m.get("reference", False), bool):
            raise ValueError(f"{here}.reference must be true or false, got {m['reference']!r}")
        if ("model" in m) == ("policy" in m):
            raise ValueError(f"{here}: give exactly one of model (a .pt file) or policy ({', '.join(BASELINES)})")
        if "policy" in m and m["policy"] not in BASELINES:
            raise ValueError(f"{here}.policy {m['policy']!r}: choose one of {list(BASELINES)}")
        candidates.append(Candidate(_name(f"{here}.name", m.get("name")), m.get("model"), m.get("policy"),
                                    bool(m.get("reference", False)) or "policy" in m))
    names = [f"{v.name}-s{s}" for v in variants for s in v.seeds] + [c.name for c in candidates]
    if not names:
        raise ValueError(f"{where}: declare at least one [[variants]] or [[models]] entry")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"{where}: trial name(s) {twice} declared twice")
    validate = _judging(f"{where}: [validate]", doc.get("validate", {}), VALIDATION_SPLITS, "validation")
    select = doc.get("select", {})
    if not isinstance(select, dict):
        raise ValueError(f"{where}: [select] must be a table")
    _check_keys(f"{where}: [select]", select, ("metric", "split"))
    if "split" in select and select["split"] != validate.split:
        raise ValueError(f"{where}: [select].split {select['split']!r} must be the [validate] split "
                         f"({validate.split!r}): a choice reads validation episodes only")
    metric = select.get("metric", "success_rate")
    if metric not in METRICS:
        raise ValueError(f"{where}: [select].metric {metric!r}: choose one of {list(METRICS)}")
    test = _judging(f"{where}: [test]", doc["test"], TEST_SPLITS, "test") if "test" in doc else None
    report = doc.get("report", {})
    if not isinstance(report, dict):
        raise ValueError(f"{where}: [report] must be a table")
    _check_keys(f"{where}: [report]", report, ("metrics", "paper", "paper_metric", "paper_source", "title"))
    budgets = doc.get("budgets", {})
    if not isinstance(budgets, dict) or not all(isinstance(b, dict) for b in budgets.values()):
        raise ValueError(f"{where}: [budgets] must hold tables, e.g. [budgets.quick]")
    for bname, b in budgets.items():
        _check_keys(f"{where}: [budgets.{bname}]", b,
                    ("episodes", "seeds", "validate_episodes", "test_episodes", "test", "distill_set"))
        if "distill_set" in b:
            _str_list(f"{where}: [budgets.{bname}].distill_set", b["distill_set"])
        if not isinstance(b.get("test", True), bool):
            raise ValueError(f"{where}: [budgets.{bname}].test must be true or false, got {b['test']!r}")
        if "seeds" in b:
            _seeds(f"{where}: [budgets.{bname}].seeds", b["seeds"])
    spec = StudySpec(name, str(doc.get("description", "")), train, tuple(variants), tuple(candidates), validate,
                     metric, test, report, budgets, text)
    for v in spec.variants:  # every variant's configs are built (and so type-checked) now, not mid-study
        try:
            if v.options.get("recipe", "rl") == "distill":
                distill_config(v.options.get("distill_set", ()), seed=0)
            else:
                new_run_configs(**{**v.options, "seed": 0})
        except (ValueError, TypeError) as e:
            raise ValueError(f"{where}: variant {v.name!r}: {e}") from None
    return spec


def load_spec(path: str | Path) -> StudySpec:
    """The study in TOML file ``path``; ValueError naming the file when it is missing or invalid."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"study spec {p} does not exist (shipped specs: ldvrl-bench study list)")
    return parse_spec(p.read_text(encoding="utf-8"), where=str(p))


def canonical(obj: Any) -> str:
    """THE canonical JSON of a config (sorted keys, tuples as lists): what trial keys hash."""
    return json.dumps(obj, sort_keys=True, default=list, separators=(",", ":"))


__all__ = ["BASELINES", "METRICS", "SEED_SETS", "SPEC_FORMAT", "Candidate", "Judging", "StudySpec", "Variant",
           "canonical", "load_spec", "parse_spec"]
