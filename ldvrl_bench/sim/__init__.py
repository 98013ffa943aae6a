"""The embedded tracking world: PyBullet scene, UAV motion, target path, camera, env and reward."""

from ldvrl_bench.sim.config import EnvConfig, RewardConfig
from ldvrl_bench.sim.env import TrackingEnv
from ldvrl_bench.sim.path import TargetPath
from ldvrl_bench.sim.reward import REWARD_CASES, compute_reward

__all__ = ["EnvConfig", "RewardConfig", "TrackingEnv", "TargetPath", "REWARD_CASES", "compute_reward"]
