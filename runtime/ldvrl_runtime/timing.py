"""THE timing harness: every latency figure in ldvrl-bench and ldvrl-run comes from here.

Method (MLPerf SingleStream style): one input at a time; warm-up calls are made and discarded (so the
first call, which pays for lazy allocation and kernel selection, is never timed); then the callable is
timed call by call with ``time.perf_counter_ns`` until both a minimum count and a minimum time are
reached. The whole distribution is kept, and p50/p90/p99/mean are derived from it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class TimingResult:
    """Latency distribution of one timed callable (all times in milliseconds)."""

    samples_ms: list[float] = field(repr=False)
    warmup: int = 0

    @property
    def n(self) -> int:
        return len(self.samples_ms)

    def _pct(self, q: float) -> float:
        return float(np.percentile(np.asarray(self.samples_ms), q))

    @property
    def p50_ms(self) -> float:
        return self._pct(50)

    @property
    def p90_ms(self) -> float:
        return self._pct(90)

    @property
    def p99_ms(self) -> float:
        return self._pct(99)

    @property
    def mean_ms(self) -> float:
        return float(np.mean(self.samples_ms))

    @property
    def throughput_per_s(self) -> float:
        """Calls per second implied by the mean latency (single stream)."""
        m = self.mean_ms
        return 1000.0 / m if m > 0 else float("inf")

    def summary(self) -> dict[str, Any]:
        """The figures a result file carries, plus the raw samples."""
        s = np.asarray(self.samples_ms)
        return {
            "n": self.n,
            "warmup": self.warmup,
            "p50_ms": self.p50_ms,
            "p90_ms": self.p90_ms,
            "p99_ms": self.p99_ms,
            "mean_ms": self.mean_ms,
            "std_ms": float(np.std(s)),
            "min_ms": float(np.min(s)),
            "max_ms": float(np.max(s)),
            "throughput_per_s": self.throughput_per_s,
            "samples_ms": [round(float(v), 6) for v in s],
        }


def time_callable(fn: Callable[[], Any], *, warmup: int = 10, min_runs: int = 30,
                  min_time_s: float = 1.0, max_runs: int | None = None) -> TimingResult:
    """Time ``fn()`` call by call after ``warmup`` untimed calls.

    Args:
        fn: a zero-argument callable (bind inputs with a lambda or functools.partial).
        warmup: untimed calls made first (at least 1: the first call is never timed).
        min_runs: timed calls at least.
        min_time_s: keep timing until this much time has been spent in timed calls.
        max_runs: stop after this many timed calls even if ``min_time_s`` is not reached.

    Returns:
        The TimingResult with every sample.
    """
    if warmup < 1:
        raise ValueError(f"warmup must be >= 1 (the first call is never timed), got {warmup}")
    if min_runs < 1:
        raise ValueError(f"min_runs must be >= 1, got {min_runs}")
    if max_runs is not None and max_runs < min_runs:
        raise ValueError(f"max_runs ({max_runs}) must be >= min_runs ({min_runs})")
    for _ in range(warmup):
        fn()
    samples: list[float] = []
    spent_ns = 0
    budget_ns = int(min_time_s * 1e9)
    clock = time.perf_counter_ns
    while len(samples) < min_runs or spent_ns < budget_ns:
        t0 = clock()
        fn()
        dt = clock() - t0
        samples.append(dt / 1e6)
        spent_ns += dt
        if max_runs is not None and len(samples) >= max_runs:
            break
    return TimingResult(samples_ms=samples, warmup=warmup)


class StageTimer:
    """Per-stage latency of a pipeline that runs in a loop (detect, preprocess, infer, total...).

    Where :func:`time_callable` times one callable in isolation, a StageTimer accounts for the
    stages of live calls: ``with timer.stage("detect"): ...`` appends one sample to that stage. The
    samples are kept whole, and :meth:`result` turns a stage into the same :class:`TimingResult`
    (p50/p90/p99) that every other latency figure uses.
    """

    def __init__(self) -> None:
        self.samples_ms: dict[str, list[float]] = {}

    def add(self, stage: str, ms: float) -> None:
        """Record one sample of ``stage`` in milliseconds."""
        self.samples_ms.setdefault(stage, []).append(float(ms))

    def stage(self, name: str) -> _Stage:
        """A context manager that times its body as one sample of stage ``name``."""
        return _Stage(self, name)

    def result(self, stage: str) -> TimingResult:
        """The distribution of ``stage`` (ValueError naming the recorded stages when it has none)."""
        if not self.samples_ms.get(stage):
            raise ValueError(f"no samples for stage {stage!r}; recorded: {sorted(self.samples_ms)}")
        return TimingResult(samples_ms=list(self.samples_ms[stage]), warmup=0)

    def summary(self, *, with_samples: bool = False) -> dict[str, dict[str, Any]]:
        """``{stage: {n, p50_ms, p90_ms, p99_ms, mean_ms, ...}}`` for every stage with samples."""
        out: dict[str, dict[str, Any]] = {}
        for name, samples in self.samples_ms.items():
            if not samples:
                continue
            s = TimingResult(samples_ms=samples).summary()
            if not with_samples:
                s.pop("samples_ms")
            out[name] = s
        return out


class _Stage:
    __slots__ = ("_timer", "_name", "_t0")

    def __init__(self, timer: StageTimer, name: str) -> None:
        self._timer, self._name, self._t0 = timer, name, 0

    def __enter__(self) -> _Stage:
        self._t0 = time.perf_counter_ns()
        return self

    def __exit__(self, *exc: object) -> None:
        self._timer.add(self._name, (time.perf_counter_ns() - self._t0) / 1e6)
