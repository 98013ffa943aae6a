"""THE home of a run's configuration: :class:`RunConfig`, the training presets of the env, and the
``--set`` / ``--env-set`` rules that merge a user's overrides into the configs, each type-checked against
its field (an unknown name or a bad value is one ValueError naming it).
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any, TypeVar

from ldvrl_bench import ENV_ID, TOY_ENV_ID
from ldvrl_bench.agents.common import choose_precision
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.agents.registry import ALGORITHMS, ALGOS, AgentConfig
from ldvrl_bench.sim.config import EnvConfig, RewardConfig
from ldvrl_bench.sim.envs import ENVS, env_id
from ldvrl_bench.sim.toy_env import ToyTrackingEnv
from ldvrl_runtime.actions import ActionSpeeds
from ldvrl_runtime.configs import check_value, config_from_dict, config_to_dict
from ldvrl_runtime.frames import INPUT_KINDS

if TYPE_CHECKING:
    from ldvrl_bench.agents.registry import AgentConfig


@dataclass(frozen=True)
class RunConfig:
    """How a training run is executed (the algorithm's hyperparameters live in DQNConfig/DDPGConfig)."""

    algo: str = "dqn"
    """the algorithm: "dqn" or "ddpg"."""
    episodes: int = 400
    """training episodes ("epochs" in the paper; warm-up episodes are not counted)"""
    seed: int = 0
    """seeds the networks' initialisation, the loop's RNG and the episodes' env seeds"""
    env: str = "uav"
    """a Gymnasium id (ldvrl/UAVTracking-v0, ldvrl/ToyTracking-v0) or its short name "uav" / "toy"."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """EnvConfig fields (tracking env) or ToyTrackingEnv arguments (toy task)"""
    wrappers: tuple[tuple[str, dict[str, Any]], ...] = ()
    """sensor wrappers around the training env, innermost first (``sim.wrappers``: domain randomisation)"""
    input_kind: str = "depth"
    """network input: "depth" or "rgb" frames"""
    checkpoint_every: int = 25
    """write a checkpoint every this many training episodes (and at the end)"""
    snapshot_every: int = 0
    """also keep the policy as ``snapshots/model-EPISODE.pt`` every this many episodes (a multiple of
    ``checkpoint_every``; 0 = none): DQN's greedy policy swings between checkpoints, so the model to ship is
    chosen among snapshots on validation seeds (docs/generalisation.md), never on the test seeds"""
    torch_threads: int = 1
    """torch intra-op threads (1: robust on a shared machine, see docs/agents.md)"""
    tensorboard: bool = True
    """write TensorBoard scalars under ``tb/``"""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"RunConfig.algo must be one of {ALGOS}, got {self.algo!r}")
        if self.env not in ENVS:
            raise ValueError(f"RunConfig.env must be one of {ENVS}, got {self.env!r}")
        if self.input_kind not in INPUT_KINDS:
            raise ValueError(f"RunConfig.input_kind must be one of {INPUT_KINDS}, got {self.input_kind!r}")
        for name, minimum in (("episodes", 1), ("seed", 0), ("checkpoint_every", 1), ("torch_threads", 1)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < minimum:
                raise ValueError(f"RunConfig.{name} must be an integer >= {minimum}, got {v!r}")
        if not isinstance(self.snapshot_every, int) or isinstance(self.snapshot_every, bool) or \
                self.snapshot_every < 0 or self.snapshot_every % self.checkpoint_every:
            raise ValueError(f"RunConfig.snapshot_every must be 0 or a multiple of checkpoint_every "
                             f"({self.checkpoint_every}), got {self.snapshot_every!r}")
        if not isinstance(self.env_kwargs, dict):
            raise ValueError(f"RunConfig.env_kwargs must be a dict, got {type(self.env_kwargs).__name__}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunConfig:
        """THE config rule: unknown keys refused by name, missing ones get their defaults."""
        return config_from_dict(cls, d)


def _check_toy_value(key: str, value: Any) -> Any:
    """``value`` for the toy env's constructor argument ``key``; ValueError naming it when ``key`` is none of
    them or ``value`` is not of its default's type (an int where a float is taken is fine)."""
    params = {n: q.default for n, q in inspect.signature(ToyTrackingEnv.__init__).parameters.items() if n != "self"}
    if key not in params:
        raise ValueError(f"ToyTrackingEnv: unknown field {key!r}; valid fields: {sorted(params)}")
    default = params[key]
    kinds: tuple[type, ...] = (int, float) if isinstance(default, float) else (type(default),)
    if isinstance(value, bool) != isinstance(default, bool) or not isinstance(value, kinds):
        raise ValueError(f"ToyTrackingEnv.{key} must be {type(default).__name__}, got {value!r}")
    return value


def apply_env_overrides(env: str, env_kwargs: dict[str, Any], overrides: dict[str, Any] | None) -> dict[str, Any]:
    """``env_kwargs`` with ``overrides`` set; for the tracking env each is type-checked against its
    ``EnvConfig`` field (``ldvrl_runtime.configs.check_value``: an unknown name or a bad value is a
    ValueError naming it), and ``reward.FIELD`` / ``speeds.FIELD`` set one field of those nested configs."""
    out = dict(env_kwargs)
    if not overrides:
        return out

    if env_id(env) == TOY_ENV_ID:  # the toy task's constructor checks its values; its names and types here
        return {**out, **{key: _check_toy_value(key, value) for key, value in overrides.items()}}
    if env_id(env) != ENV_ID:  # another Gymnasium id: its constructor checks its own arguments
        return {**out, **overrides}

    nested = {"reward": RewardConfig, "speeds": ActionSpeeds}
    for key, value in overrides.items():
        head, _, sub = key.partition(".")
        if sub and head in nested:
            current = out.get(head)
            base = dict(current) if isinstance(current, dict) else config_to_dict(nested[head]())
            base[sub] = check_value(nested[head], sub, value)
            out[head] = base
        else:
            out[key] = check_value(EnvConfig, key, value)
    EnvConfig.from_dict(out)  # the whole config's own checks (ranges, consistency) fail here, by name
    return out


#: Training presets over the suite's axes (``ldvrl-bench train --env-preset NAME``; docs/generalisation.md):
#: ``env_kwargs`` (EnvConfig fields, under any ``--env-set``) and ``wrappers`` (sensor noise in training).
#: "domain-random": a new world every episode, either path direction, target speeds uniform in
#: 1.0-2.5 m/s (1.75 +- 43%), stereo depth noise and holes, box jitter and misses, 5% dropped frames.
#: No action latency (a constant delay is a different task, not noise) and the default 40 obstacles.
#: "domain-random-obstacles": the same, with 20-80 obstacles per episode (50 +- 60%), so that the density of
#: obstacles-x2 (80) is inside the training distribution instead of twice its only value.
_DOMAIN_RANDOM_ENV: dict[str, Any] = {"world_seed": None, "mirror_path": "random", "target_speed_mps": 1.75,
                                      "speed_jitter": 0.43}


_TRAINING_SENSORS: tuple[tuple[str, dict[str, Any]], ...] = (("stereo_depth", {}), ("box_noise", {}),
                                                             ("frame_drop", {"drop_prob": 0.05}))


TRAINING_PRESETS: dict[str, dict[str, Any]] = {
    "domain-random": {"env_kwargs": _DOMAIN_RANDOM_ENV, "wrappers": _TRAINING_SENSORS},
    "domain-random-obstacles": {"env_kwargs": {**_DOMAIN_RANDOM_ENV, "n_obstacles": 50, "obstacle_jitter": 0.6},
                                "wrappers": _TRAINING_SENSORS},
}


def training_preset(name: str) -> dict[str, Any]:
    """The env kwargs and wrappers of training preset ``name``; ValueError naming the valid ones."""
    if name not in TRAINING_PRESETS:
        raise ValueError(f"unknown env preset {name!r}: choose one of {sorted(TRAINING_PRESETS)}")
    return TRAINING_PRESETS[name]


ConfigT = TypeVar("ConfigT", bound="AgentConfig")


def parse_assignments(items: list[str], what: str) -> dict[str, Any]:
    """``["a=1", "b=true", "c=[1,2]", "d=null"]`` -> {"a": 1, "b": True, "c": [1, 2], "d": None} (JSON values,
    else strings). ``None`` / ``none`` also mean null: ``--env-set world_seed=None`` is what a Python user types."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"{what} expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        if v.strip() in ("None", "none"):
            out[k.strip()] = None
            continue
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


def apply_agent_overrides(cfg: ConfigT, overrides: dict[str, Any]) -> ConfigT:
    """``cfg`` with ``--set`` overrides (``field`` or ``network.field``), each type-checked against its field."""
    net: dict[str, Any] = {}
    top: dict[str, Any] = {}
    for k, v in overrides.items():
        if k.startswith("network."):
            key = k.split(".", 1)[1]
            net[key] = check_value(NetworkConfig, key, v)
        elif k == "network":
            raise ValueError("--set network=... is not supported: set its fields, e.g. --set network.fc_dims=[64]")
        else:
            top[k] = check_value(type(cfg), k, v)
    return replace(cfg, network=replace(cfg.network, **net), **top)


def new_run_configs(*, algo: str | None = None, encoder: str | None = None, input_kind: str | None = None,
                    preset: str | None = None, episodes: int | None = None, seed: int | None = None,
                    env: str | None = None, env_set: Sequence[str] = (), env_preset: str | None = None,
                    agent_set: Sequence[str] = (), precision: str | None = None, checkpoint_every: int | None = None,
                    snapshot_every: int | None = None, threads: int | None = None,
                    tensorboard: bool | None = None, cpu_flags: frozenset[str] | None = None,
                    on_note: Callable[[str], None] | None = None) -> tuple[RunConfig, AgentConfig]:
    """The configs of a new training run from ``ldvrl-bench train``'s options (None: the default), merged in
    one order: the algorithm's preset, then ``--set`` (``agent_set``), ``--encoder`` and ``--precision``; the
    env preset's kwargs and wrappers, then ``--env-set``. Every value is type-checked against its field.

    Without ``--precision`` (or ``--set precision=``), the precision is the one for this CPU
    (``choose_precision``: a preset's bf16 becomes fp32 without hardware bfloat16, read from ``cpu_flags`` or
    /proc/cpuinfo); ``on_note`` gets the line saying so.

    Raises:
        ValueError: naming the bad option or value (an unknown algorithm, preset, field or env preset, a
            value of the wrong type, ``--encoder`` disagreeing with ``--set network.encoder``).
    """
    algo = algo or "dqn"
    if algo not in ALGORITHMS:
        raise ValueError(f"--algo must be {' or '.join(ALGORITHMS)}, got {algo!r}")
    cfg: AgentConfig = ALGORITHMS[algo][0].preset_named(preset or "paper")
    overrides = parse_assignments(list(agent_set), "--set")
    if encoder is not None:
        if overrides.get("network.encoder", encoder) != encoder:
            raise ValueError(f"--encoder {encoder} and --set network.encoder={overrides['network.encoder']} "
                             f"disagree: give one")
        overrides["network.encoder"] = encoder
    if precision is not None:
        overrides["precision"] = precision
    update_precision, note = choose_precision(cfg.precision, overrides.get("precision"), cpu_flags,
                                              f"the {preset or 'paper'} preset")
    overrides["precision"] = update_precision
    if note is not None and on_note is not None:
        on_note(note)
    cfg = apply_agent_overrides(cfg, overrides)
    env_kwargs: dict[str, Any] = {}
    wrappers: tuple[tuple[str, dict[str, Any]], ...] = ()
    if env_preset is not None:
        chosen = training_preset(env_preset)
        env_kwargs, wrappers = dict(chosen["env_kwargs"]), chosen["wrappers"]
    # the one --env-set rule (evaluate's too): type-checked by field, reward.FIELD / speeds.FIELD nested
    env_kwargs = apply_env_overrides(env or "uav", env_kwargs, parse_assignments(list(env_set), "--env-set"))
    rc = RunConfig(algo=algo, episodes=episodes or 400, seed=seed or 0, env=env or "uav",
                   env_kwargs=env_kwargs, wrappers=wrappers, input_kind=input_kind or "depth",
                   checkpoint_every=checkpoint_every or 25, snapshot_every=snapshot_every or 0,
                   torch_threads=threads or 1, tensorboard=True if tensorboard is None else tensorboard)
    return rc, cfg
