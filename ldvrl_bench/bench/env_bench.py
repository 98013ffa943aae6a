"""Env throughput against the bare renderer on the same scene and camera poses."""

from __future__ import annotations

import gc
import time
from typing import Any

import numpy as np

from ldvrl_bench.sim import EnvConfig, TrackingEnv
from ldvrl_bench.sim.quiet_pybullet import pybullet as p
from ldvrl_bench.sim.world import view_matrix
from ldvrl_runtime.provenance import rss_bytes


def bench_env(steps: int = 300, seed: int = 0, config: EnvConfig | None = None,
              obs_mode: str = "depth", chunk_steps: int = 50) -> dict[str, Any]:
    """Time ``steps`` env steps (seeded random actions) against the bare renderer on the same poses.

    The env run records every camera pose it renders; the bare-renderer run replays exactly those
    poses through ``pybullet.getCameraImage`` alone (same scene, size, FOV and renderer), so
    ``env_overhead = 1 - frames_per_s / renderer_frames_per_s`` is what physics, collision checks and
    observation assembly add on top of drawing.

    Args:
        steps: env steps to time (after one untimed warm-up episode reset).
        seed: seed of the env and the action stream.
        config: env config (default ``EnvConfig()``).
        obs_mode: observation mode to time.
        chunk_steps: env steps per alternating env/renderer chunk.

    Returns:
        ``steps_per_s``, ``frames_per_s``, ``renderer_frames_per_s``, ``env_to_renderer_ratio``,
        ``episodes``, ``rss_delta_bytes`` (memory the env added), ``rss_bytes``.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    cfg = config or EnvConfig()
    gc.collect()
    rss0 = rss_bytes()
    env = TrackingEnv(config=cfg, obs_mode=obs_mode)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    for _ in range(3):  # warm-up: first renders allocate buffers
        _, _, te, tr, _ = env.step(int(rng.integers(8)))
        if te or tr:
            env.reset()
    # Env and bare renderer are timed in alternating chunks (the renderer replays exactly the camera
    # poses the env chunk rendered), so that a change in machine load hits both sides alike.
    assert env.world is not None
    client = env.world.client
    proj = env.world.projection_matrix(cfg.frame_width, cfg.frame_height, cfg.fov_deg, cfg.near_plane_m,
                                       cfg.max_depth_m)  # the env's own camera
    episodes = 0
    frames = 0
    env_s = 0.0
    render_s = 0.0
    done_steps = 0
    while done_steps < steps:
        chunk = min(chunk_steps, steps - done_steps)
        env.pose_log = []
        t0 = time.perf_counter()
        for _ in range(chunk):
            _, _, te, tr, _ = env.step(int(rng.integers(8)))
            if te or tr:
                episodes += 1
                env.reset()
        env_s += time.perf_counter() - t0
        done_steps += chunk
        poses = env.pose_log
        env.pose_log = None
        frames += len(poses)  # resets render frames too: every frame the env drew counts
        client = env.world.client
        views = [view_matrix(eye, yaw, pitch, client) for eye, yaw, pitch in poses]
        t0 = time.perf_counter()
        for view in views:
            p.getCameraImage(cfg.frame_width, cfg.frame_height, view, proj, shadow=0,
                             renderer=p.ER_TINY_RENDERER, physicsClientId=client)
        render_s += time.perf_counter() - t0
    rss1 = rss_bytes()
    env.close()
    frames_per_s = frames / env_s
    renderer_fps = frames / render_s
    return {
        "steps": steps,
        "episodes": episodes,
        "frames": frames,
        "obs_mode": obs_mode,
        "steps_per_s": steps / env_s,
        "frames_per_s": frames_per_s,
        "renderer_frames_per_s": renderer_fps,
        "env_to_renderer_ratio": frames_per_s / renderer_fps,
        "rss_delta_bytes": max(0, rss1 - rss0),
        "rss_bytes": rss1,
    }
