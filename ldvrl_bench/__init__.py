"""ldvrl-bench: the paper's UAV tracking world, agents, experiments and benchmarks.

Importing this package registers the Gymnasium ids ``ldvrl/UAVTracking-v0`` (the PyBullet tracking
env) and ``ldvrl/ToyTracking-v0`` (the tiny task of ``ldvrl_bench.sim.toy_env`` with the same
observation/action contract, for fast learning tests), when gymnasium is installed (the ``[sim]`` extra).
Training and evaluation build both through ``gymnasium.make``.
"""

__version__ = "0.1.0"

ENV_ID = "ldvrl/UAVTracking-v0"
TOY_ENV_ID = "ldvrl/ToyTracking-v0"
#: Gymnasium id -> entry point of every env this package registers.
ENV_ENTRY_POINTS = {ENV_ID: "ldvrl_bench.sim.env:TrackingEnv",
                    TOY_ENV_ID: "ldvrl_bench.sim.toy_env:ToyTrackingEnv"}


def _register() -> None:
    try:
        import gymnasium
    except ImportError:  # the runtime-only install has no simulator
        return
    for env_id, entry_point in ENV_ENTRY_POINTS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=None,
                               disable_env_checker=True)


_register()
