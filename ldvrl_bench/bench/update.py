"""Where a training step's time goes: env step vs action selection vs replay sampling vs gradient update.

Run ``ldvrl-bench bench update [--out FILE] [--compile] [--ddpg]`` (a few minutes); ``--what checkpoint``
measures only what a checkpoint costs (:func:`bench_checkpoint`); ``--what options`` only what the DQN
options cost (:func:`time_dqn_options`: sample + update of the tuned preset with each). Every
figure comes from :func:`ldvrl_runtime.timing.time_callable` (warm-up discarded, per-call samples),
measuring the real agent's ``update`` on a full replay of random transitions with the paper's network.
The update variants measured:

* ``plain``: fp32, contiguous tensors, torch's default (foreach) Adam: "plain torch".
* ``fused``: + the fused Adam kernel (identical update rule).
* ``fused+cl``: + channels_last memory format (identical math): the default of both presets.
* ``fused+cl+bf16``: + bfloat16 autocast in the forward passes (weights and optimiser stay fp32).
* ``...+compile``: torch.compile of the networks (``--compile``; ~40 s of compilation first).

each with 2 and 1 torch threads. The projection multiplies the per-step costs by a step count.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from typing import Any

import numpy as np
import torch

from ldvrl_bench.agents.ddpg import DDPGAgent, DDPGConfig
from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_bench.sim import EnvConfig, TrackingEnv
from ldvrl_bench.training.checkpoint import latest_checkpoint, read_checkpoint, write_checkpoint
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.provenance import peak_rss_bytes, rss_bytes
from ldvrl_runtime.timing import time_callable

VARIANTS: dict[str, dict[str, Any]] = {
    "plain": {"fused": False, "channels_last": False, "precision": "fp32"},
    "fused": {"fused": True, "channels_last": False, "precision": "fp32"},
    "fused+cl": {"fused": True, "channels_last": True, "precision": "fp32"},
    "fused+cl+bf16": {"fused": True, "channels_last": True, "precision": "bf16"},
}


def random_replay(spec: FrameSpec, n: int, seed: int, action_shape: tuple[int, ...] = (),
                  episode_len: int = 50, capacity: int | None = None, n_step: int = 1,
                  gamma: float | None = None) -> ReplayBuffer:
    """A replay (of ``capacity``, default ``n``; ``n_step`` returns) holding ``n`` transitions of random depth
    frames and boxes (episodes of ``episode_len``)."""
    rng = np.random.default_rng(seed)
    rb = ReplayBuffer(capacity or n, spec, action_shape=action_shape, n_step=n_step, gamma=gamma)
    base = rng.uniform(0.0, spec.max_depth_m, size=(64, spec.n_frames, spec.height, spec.width)).astype(np.float32)

    def obs(i: int) -> dict[str, np.ndarray]:
        x1 = float(rng.uniform(0, spec.width - 10))
        return {"depth_frames": base[i % 64], "bounding_box": np.array([x1, 20, x1 + 10, 40], np.float32)}

    i = 0
    while len(rb) < n:
        rb.start_episode(obs(i))
        for t in range(episode_len):
            i += 1
            act: Any = int(rng.integers(8)) if not action_shape else rng.uniform(-1, 1, action_shape)
            rb.add(act, float(rng.uniform(-1, 1)), t == episode_len - 1, obs(i))
            if len(rb) >= n:
                break
    return rb


def time_update(algo: str, variant: dict[str, Any], threads: int, replay: ReplayBuffer, *, compile_nets: bool,
                min_time_s: float, seed: int = 0) -> dict[str, Any]:
    """Per-update latency of ``algo``'s real ``update`` (sampling included and timed separately)."""
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    spec = replay.spec
    agent: DQNAgent | DDPGAgent
    if algo == "dqn":
        agent = DQNAgent(replace(DQNConfig.paper(), precision=variant["precision"],
                                 channels_last=variant["channels_last"]), spec, fused_adam=variant["fused"])
        if compile_nets:
            agent.q = torch.compile(agent.q)  # type: ignore[assignment]
            agent.target_q = torch.compile(agent.target_q)  # type: ignore[assignment]
    else:
        agent = DDPGAgent(replace(DDPGConfig.paper(), precision=variant["precision"],
                                  channels_last=variant["channels_last"]), spec, fused_adam=variant["fused"])
    rng = np.random.default_rng(seed)
    batches = [replay.sample(64, rng) for _ in range(8)]
    k = [0]

    def step() -> None:
        agent.update(batches[k[0] % len(batches)])
        k[0] += 1

    t0 = time.perf_counter()
    step()
    first_call_s = time.perf_counter() - t0
    res = time_callable(step, warmup=5 if compile_nets else 3, min_runs=10, min_time_s=min_time_s)
    sample = time_callable(lambda: replay.sample(64, rng), warmup=3, min_runs=20, min_time_s=0.3)
    out = res.summary()
    out.pop("samples_ms")
    return {"update": out, "first_call_s": first_call_s, "sample_p50_ms": sample.p50_ms}


def time_env_and_act(threads: int, steps: int, seed: int = 0) -> dict[str, Any]:
    """TrackingEnv.step and one greedy forward (batch 1), as the training loop calls them."""
    torch.set_num_threads(threads)
    env = TrackingEnv(config=EnvConfig(), obs_mode="depth")
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    state: dict[str, Any] = {"obs": obs, "ep": 0}

    def env_step() -> None:
        o, _, term, trunc, _ = env.step(int(rng.integers(8)))
        state["obs"] = o
        if term or trunc:
            state["ep"] += 1
            state["obs"], _ = env.reset(seed=seed + state["ep"])

    env_t = time_callable(env_step, warmup=3, min_runs=steps, min_time_s=1.0)
    agent = DQNAgent(DQNConfig.paper(), env.frame_spec)
    act_t = time_callable(lambda: agent.greedy_action(state["obs"]), warmup=3, min_runs=50, min_time_s=0.5)
    env.close()
    return {"env_step_p50_ms": env_t.p50_ms, "env_step_mean_ms": env_t.mean_ms,
            "act_p50_ms": act_t.p50_ms, "act_mean_ms": act_t.mean_ms}


def run(compile_nets: bool = False, ddpg: bool = False, min_time_s: float = 3.0,
        thread_options: tuple[int, ...] = (2, 1), env_steps: int = 200) -> dict[str, Any]:
    spec = FrameSpec()
    replay = random_replay(spec, 10_000, seed=0)
    updates: list[dict[str, Any]] = []
    variants = dict(VARIANTS)
    if compile_nets:
        variants["fused+cl+compile"] = dict(VARIANTS["fused+cl"])
    for threads in thread_options:
        for name, v in variants.items():
            r = time_update("dqn", v, threads, replay, compile_nets=name.endswith("compile"), min_time_s=min_time_s)
            updates.append({"algo": "dqn", "variant": name, "threads": threads, **v, **r})
            print(f"dqn  {name:18s} threads={threads}  p50 {r['update']['p50_ms']:6.1f} ms  "
                  f"mean {r['update']['mean_ms']:6.1f} ms", flush=True)
    if ddpg:
        dreplay = random_replay(spec, 10_000, seed=0, action_shape=(8,))
        for name in ("plain", "fused+cl", "fused+cl+bf16"):
            r = time_update("ddpg", VARIANTS[name], thread_options[0], dreplay, compile_nets=False,
                            min_time_s=min_time_s)
            updates.append({"algo": "ddpg", "variant": name, "threads": thread_options[0], **VARIANTS[name], **r})
            print(f"ddpg {name:18s} threads={thread_options[0]}  p50 {r['update']['p50_ms']:6.1f} ms", flush=True)
    env = {t: time_env_and_act(t, env_steps) for t in thread_options}
    for t, e in env.items():
        print(f"env step (threads={t}) p50 {e['env_step_p50_ms']:.1f} ms, greedy act p50 {e['act_p50_ms']:.2f} ms")
    return {"updates": updates, "env": {str(k): v for k, v in env.items()},
            "replay_bytes": replay.nbytes}


#: ``--options``: the tuned preset alone and with each of the DQN options (DQNConfig fields).
DQN_OPTIONS: dict[str, dict[str, Any]] = {
    "tuned": {}, "tuned+n_step=3": {"n_step": 3}, "tuned+dueling": {"dueling": True},
    "tuned+n_step=3+dueling": {"n_step": 3, "dueling": True},
    "tuned+mirror_symmetric": {"mirror_symmetric": True},
    # the preset's bf16 against fp32: the ratio says whether this CPU does bfloat16 in hardware
    "tuned+precision=fp32": {"precision": "fp32"},
    "tuned+precision=fp32+mirror_symmetric": {"precision": "fp32", "mirror_symmetric": True},
}


def time_dqn_options(threads: int = 1, calls: int = 120, seed: int = 0) -> dict[str, Any]:
    """ms per training step's learning work (replay sample of 64 + ``update``) of the tuned DQN with each of
    ``DQN_OPTIONS``, on a full replay of random full-size depth transitions (one replay per ``n_step``).

    The variants take turns call by call (``calls`` timed calls each, after 3 untimed), so a change in the
    machine's load hits all of them alike; the figures that count are their ratios to the tuned preset.
    """
    torch.set_num_threads(threads)
    spec = FrameSpec()
    gamma = DQNConfig.tuned().gamma
    replays = {n: random_replay(spec, 10_000, seed=0, n_step=n, gamma=gamma)
               for n in sorted({int(o.get("n_step", 1)) for o in DQN_OPTIONS.values()})}
    rng = np.random.default_rng(seed)
    agents: dict[str, tuple[DQNAgent, ReplayBuffer]] = {}
    for name, opts in DQN_OPTIONS.items():
        torch.manual_seed(seed)
        agents[name] = (DQNAgent(DQNConfig.tuned(**opts), spec), replays[int(opts.get("n_step", 1))])
    learn: dict[str, list[float]] = {n: [] for n in DQN_OPTIONS}
    sample: dict[str, list[float]] = {n: [] for n in DQN_OPTIONS}
    for i in range(calls + 3):
        for name, (agent, replay) in agents.items():
            t0 = time.perf_counter()
            batch = replay.sample(64, rng)
            t1 = time.perf_counter()
            agent.update(batch)
            t2 = time.perf_counter()
            if i >= 3:
                sample[name].append(1e3 * (t1 - t0))
                learn[name].append(1e3 * (t2 - t0))
    rows = []
    base = float(np.median(learn["tuned"]))
    for name in DQN_OPTIONS:
        p50 = float(np.median(learn[name]))
        rows.append({"variant": name, **DQN_OPTIONS[name], "threads": threads, "calls": calls,
                     "sample_plus_update_p50_ms": p50, "sample_p50_ms": float(np.median(sample[name])),
                     "update_p50_ms": float(np.median(np.subtract(learn[name], sample[name]))),
                     "ratio_to_tuned": p50 / base})
        print(f"{name:38s} threads={threads}  sample+update p50 {p50:6.1f} ms  (x{p50 / base:.3f})  "
              f"sample {rows[-1]['sample_p50_ms']:5.2f} ms  update {rows[-1]['update_p50_ms']:6.1f} ms", flush=True)
    return {"dqn_options": rows}


def bench_replay(capacity: int = 10_000, input_kind: str = "depth", episode_len: int = 50, seed: int = 0,
                 batch_size: int = 64, min_time_s: float = 1.0) -> dict[str, Any]:
    """Fill a replay with ``capacity`` transitions of full-size random observations; memory and sampling.

    Returns:
        ``bytes`` (what the buffer's arrays hold), ``rss_delta_bytes`` (process RSS growth from before the
        buffer exists to after it is full), the naive float32 (s, s') size for comparison, the fill rate
        and sample throughput.
    """
    spec = FrameSpec(input_kind=input_kind)
    rng = np.random.default_rng(seed)
    pool: list[dict[str, np.ndarray]]
    if input_kind == "depth":
        pool = [{"depth_frames": rng.uniform(0, spec.max_depth_m, (spec.n_frames, spec.height, spec.width))
                 .astype(np.float32)} for _ in range(16)]
    else:
        pool = [{"rgb_frames": rng.integers(0, 256, (spec.n_frames, spec.height, spec.width, 3), dtype=np.uint8)}
                for _ in range(16)]
    for i, o in enumerate(pool):
        o["bounding_box"] = np.array([10 + i, 20, 40 + i, 50], dtype=np.float32)
    rss0 = rss_bytes()
    rb = ReplayBuffer(capacity, spec)
    t0 = time.perf_counter()
    i = 0
    while len(rb) < capacity:
        rb.start_episode(pool[i % 16])
        for t in range(episode_len):
            i += 1
            rb.add(int(rng.integers(8)), float(rng.uniform(-1, 1)), t == episode_len - 1, pool[i % 16])
            if len(rb) >= capacity:
                break
    fill_s = time.perf_counter() - t0
    rss1 = rss_bytes()
    sample = time_callable(lambda: rb.sample(batch_size, rng), warmup=3, min_runs=20, min_time_s=min_time_s)
    obs_floats = int(np.prod(rb.frame_shape))
    return {
        "capacity": capacity, "transitions": len(rb), "input_kind": input_kind, "obs_slots": rb.obs_slots,
        "episode_len": episode_len, "bytes": rb.nbytes, "rss_delta_bytes": rss1 - rss0,
        "naive_float32_bytes": 2 * capacity * obs_floats * 4,
        "bytes_per_transition": rb.nbytes / capacity,
        "quantisation_max_error_m": spec.max_depth_m / 510 if input_kind == "depth" else 0.0,
        "fill_transitions_per_s": capacity / fill_s, "batch_size": batch_size,
        "sample_p50_ms": sample.p50_ms, "sample_batches_per_s": sample.throughput_per_s,
        "sample_transitions_per_s": sample.throughput_per_s * batch_size,
    }


def checkpoint_phase(phase: str, directory: str, transitions: int, capacity: int = 10_000) -> dict[str, Any]:
    """One measurement of :func:`bench_checkpoint`, run in a fresh process (so that peak RSS is its own).

    ``write``: the paper's DQN and a replay of ``capacity`` holding ``transitions`` random full-size depth
    transitions (a run's state), then one timed checkpoint into ``directory``. ``resume``: the same
    agent and an empty replay of ``capacity``, then the timed read of that checkpoint.
    """
    from pathlib import Path


    spec = FrameSpec()
    agent = DQNAgent(DQNConfig.paper(), spec)
    root = Path(directory)
    if phase == "write":
        rb = random_replay(spec, transitions, seed=0, capacity=capacity)
        t0 = time.perf_counter()
        ck = write_checkpoint(root, "ckpt-000001", agent, rb, {"episode": 1})
        seconds = time.perf_counter() - t0
        files = json.loads((ck / "manifest.json").read_text(encoding="utf-8"))["files"]
        return {"phase": phase, "transitions": len(rb), "seconds": seconds, "bytes": sum(files.values()),
                "replay_frames_bytes": files["replay_frames.npy"], "peak_rss_bytes": peak_rss_bytes()}
    if phase == "resume":
        rb = ReplayBuffer(capacity, spec)
        t0 = time.perf_counter()
        read_checkpoint(latest_checkpoint(root), agent, rb)
        seconds = time.perf_counter() - t0
        return {"phase": phase, "transitions": len(rb), "seconds": seconds, "peak_rss_bytes": peak_rss_bytes()}
    raise ValueError(f"phase must be write or resume, got {phase!r}")


def bench_checkpoint(sizes: tuple[int, ...] = (1_050, 10_000), capacity: int = 10_000) -> dict[str, Any]:
    """What a checkpoint costs (bytes, seconds) for a short run and a full replay, and resume's peak RSS
    beside the peak RSS of the process that built the same state (a fresh run's), each in its own process."""
    import subprocess
    import sys
    import tempfile

    rows: list[dict[str, Any]] = []
    for n in sizes:
        with tempfile.TemporaryDirectory(prefix="ldvrl-ckpt-") as d:
            res = {}
            for phase in ("write", "resume"):
                code = ("import json, sys; from ldvrl_bench.bench.update import checkpoint_phase; "
                        "print(json.dumps(checkpoint_phase(sys.argv[1], sys.argv[2], int(sys.argv[3]), "
                        "int(sys.argv[4]))))")
                out = subprocess.run([sys.executable, "-c", code, phase, d, str(n), str(capacity)],
                                     capture_output=True, text=True, check=True).stdout
                res[phase] = json.loads(out.strip().splitlines()[-1])
            rows.append({"transitions": n, "capacity": capacity, "checkpoint_bytes": res["write"]["bytes"],
                         "write_s": res["write"]["seconds"], "read_s": res["resume"]["seconds"],
                         "fresh_peak_rss_bytes": res["write"]["peak_rss_bytes"],
                         "resume_peak_rss_bytes": res["resume"]["peak_rss_bytes"]})
            print(f"{n:6d} transitions: checkpoint {rows[-1]['checkpoint_bytes'] / 1e6:7.1f} MB, write "
                  f"{rows[-1]['write_s']:.2f} s, read {rows[-1]['read_s']:.2f} s; peak RSS fresh "
                  f"{rows[-1]['fresh_peak_rss_bytes'] / 2**20:.0f} MiB, resumed "
                  f"{rows[-1]['resume_peak_rss_bytes'] / 2**20:.0f} MiB", flush=True)
    return {"checkpoints": rows}


def project(update_ms: float, env_ms: float, act_ms: float, steps: int, warmup_steps: int = 1000,
            updates_per_step: float = 1.0) -> float:
    """Seconds of a run with ``steps`` training steps: warm-up env steps + (env + act + update) per step."""
    return (warmup_steps * env_ms + steps * (env_ms + act_ms + updates_per_step * update_ms)) / 1000.0
