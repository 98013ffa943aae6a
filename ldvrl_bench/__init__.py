"""ldvrl-bench: the paper's UAV tracking world, agents, experiments and benchmarks.

Importing this package registers the Gymnasium id ``ldvrl/UAVTracking-v0`` (when gymnasium is
installed, i.e. with the ``[sim]`` extra).
"""

__version__ = "0.1.0"

ENV_ID = "ldvrl/UAVTracking-v0"


def _register() -> None:
    try:
        import gymnasium
    except ImportError:  # the runtime-only install has no simulator
        return
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="ldvrl_bench.sim.env:TrackingEnv",
                           max_episode_steps=None, disable_env_checker=True)


_register()
