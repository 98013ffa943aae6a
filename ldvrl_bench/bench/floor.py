"""The latency floor of one policy decision on this CPU: what no implementation could beat.

A decision runs the Q-network once on one observation. Two lower bounds on its time:

* **compute**: the network's FLOPs over this core's measured fp32 GEMM rate (a large square
  ``torch.mm`` on one thread: the best case for the matrix units, which a batch-1 network never
  reaches);
* **memory**: the network's weight bytes over the measured read bandwidth (every weight is read once
  per decision; at batch 1 the big fully connected layer, 4992 x 512 in the paper's network, is a
  matrix-vector product that cannot reuse what it reads). Bandwidth is measured twice: on a buffer
  the size of the weights, read over and over (it stays in the caches, as the weights do between
  decisions when nothing else runs: the rate that applies to the benchmark) and on a buffer far
  larger than the last-level cache (DRAM: what applies when other work evicts the weights).

The floor is the larger of the compute bound and the cached-memory bound; a measured latency is
reported as a multiple of it.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
from torch import nn


def count_flops(net: nn.Module, *example_inputs: torch.Tensor) -> dict[str, int]:
    """FLOPs (2 x multiply-accumulates) of one forward pass, by layer type, counted with forward hooks.

    Counts Conv2d, Linear and LSTM (the layers that hold the weights and the work); ReLU, concat and
    reshapes are ignored (they are a fraction of a percent here).

    Returns:
        ``{"conv": ..., "linear": ..., "lstm": ..., "total": ...}`` for the given batch.
    """
    macs = {"conv": 0, "linear": 0, "lstm": 0}

    def conv_hook(m: nn.Module, inp: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        assert isinstance(m, nn.Conv2d)
        k = int(np.prod(m.kernel_size)) * (m.in_channels // m.groups)
        macs["conv"] += int(out.numel()) * k

    def linear_hook(m: nn.Module, inp: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        assert isinstance(m, nn.Linear)
        macs["linear"] += int(out.numel()) * m.in_features

    def lstm_hook(m: nn.Module, inp: tuple[torch.Tensor, ...], out: Any) -> None:
        assert isinstance(m, nn.LSTM)
        x = inp[0]
        steps = int(x.shape[0] * x.shape[1])  # batch x sequence (any layout: both are counted)
        h = m.hidden_size
        macs["lstm"] += steps * 4 * h * (m.input_size + h) * m.num_layers

    hooks = []
    for mod in net.modules():
        if isinstance(mod, nn.Conv2d):
            hooks.append(mod.register_forward_hook(conv_hook))
        elif isinstance(mod, nn.Linear):
            hooks.append(mod.register_forward_hook(linear_hook))
        elif isinstance(mod, nn.LSTM):
            hooks.append(mod.register_forward_hook(lstm_hook))
    try:
        with torch.no_grad():
            net(*example_inputs)
    finally:
        for hk in hooks:
            hk.remove()
    flops = {k: 2 * v for k, v in macs.items()}
    flops["total"] = sum(flops.values())
    return flops


def weight_bytes(net: nn.Module) -> int:
    """Bytes of the network's parameters as stored (fp32: 4 per parameter)."""
    return sum(p.numel() * p.element_size() for p in net.parameters())


def _best_seconds(fn: Any, repeats: int) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def measure_gemm_gflops(n: int = 1024, repeats: int = 10, threads: int = 1) -> float:
    """Best-of-``repeats`` fp32 GEMM rate of an n x n x n ``torch.mm`` on ``threads`` threads, GFLOP/s."""
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        g = torch.Generator().manual_seed(0)
        a = torch.rand(n, n, generator=g)
        b = torch.rand(n, n, generator=g)
        c = torch.empty(n, n)
        s = _best_seconds(lambda: torch.mm(a, b, out=c), repeats)
    finally:
        torch.set_num_threads(old)
    return 2.0 * n ** 3 / s / 1e9


def measure_read_bandwidth(nbytes: int, repeats: int = 10, threads: int = 1) -> float:
    """Best-of-``repeats`` read bandwidth of summing an ``nbytes`` fp32 buffer on ``threads`` threads, GB/s."""
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        x = torch.ones(max(1, nbytes // 4))
        s = _best_seconds(lambda: torch.sum(x), repeats)
    finally:
        torch.set_num_threads(old)
    return x.numel() * 4 / s / 1e9


def machine_rates(weights_nbytes: int, *, threads: int = 1, dram_bytes: int = 1 << 30,
                  quick: bool = False) -> dict[str, float]:
    """This CPU's measured rates: GEMM GFLOP/s, cached read GB/s (buffer of ``weights_nbytes``), DRAM GB/s.

    Args:
        weights_nbytes: size of the cached-bandwidth buffer (the policy's weights).
        threads: threads to measure on (1: the single-core floor).
        dram_bytes: size of the DRAM-bandwidth buffer (well above the last-level cache).
        quick: smaller problems and fewer repeats (tests).
    """
    reps = 3 if quick else 10
    return {
        "gemm_gflops": measure_gemm_gflops(n=256 if quick else 1024, repeats=reps, threads=threads),
        "cached_read_gbps": measure_read_bandwidth(weights_nbytes, repeats=reps, threads=threads),
        "dram_read_gbps": measure_read_bandwidth(min(dram_bytes, 1 << 24) if quick else dram_bytes,
                                                 repeats=max(2, reps // 3), threads=threads),
        "dram_buffer_bytes": float(min(dram_bytes, 1 << 24) if quick else dram_bytes),
        "threads": float(threads),
    }


def decision_floor(flops: int, nbytes: int, rates: dict[str, float]) -> dict[str, Any]:
    """The floor of one decision from its work and this machine's rates (all times in ms).

    Returns:
        ``compute_ms`` (flops / GEMM rate), ``memory_ms`` (bytes / cached read bandwidth),
        ``memory_dram_ms`` (bytes / DRAM bandwidth, for reference) and ``floor_ms`` = the larger of
        ``compute_ms`` and ``memory_ms``.
    """
    compute_ms = flops / (rates["gemm_gflops"] * 1e9) * 1e3
    memory_ms = nbytes / (rates["cached_read_gbps"] * 1e9) * 1e3
    dram_ms = nbytes / (rates["dram_read_gbps"] * 1e9) * 1e3
    return {"compute_ms": compute_ms, "memory_ms": memory_ms, "memory_dram_ms": dram_ms,
            "floor_ms": max(compute_ms, memory_ms), "bound": "compute" if compute_ms >= memory_ms else "memory"}
