"""Statistics shared by the toolkit's evaluation and ``ldvrl-run``: one bootstrap CI for both.

Both command lines report success rates as a mean over episodes with a percentile-bootstrap 95%
confidence interval, so that ``ldvrl-run`` and ``ldvrl-bench evaluate`` on the same seeds are
compared with the same arithmetic (same resample count and seed give the same interval).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def bootstrap_ci(values: Sequence[float] | np.ndarray, *, n_boot: int = 10_000, confidence: float = 0.95,
                 seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap confidence interval of the mean of ``values``.

    Args:
        values: one value per episode (e.g. 1.0 for a success, 0.0 otherwise).
        n_boot: bootstrap resamples.
        confidence: the interval's coverage, in (0, 1).
        seed: seed of the resampling (the interval is reproducible).

    Returns:
        (low, high) of the interval.

    Raises:
        ValueError: if ``values`` is empty, ``n_boot`` < 1 or ``confidence`` is not in (0, 1).
    """
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        raise ValueError("bootstrap_ci needs at least one value")
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return float(lo), float(hi)
