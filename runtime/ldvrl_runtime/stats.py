"""Statistics shared by the toolkit's evaluation and ``ldvrl-run``: one bootstrap CI for both.

Both command lines report success rates as a mean over episodes with a percentile-bootstrap 95%
confidence interval, so that ``ldvrl-run`` and ``ldvrl-bench evaluate`` on the same seeds are
compared with the same arithmetic (same resample count and seed give the same interval).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: The most bootstrap resamples a command may ask for (``--n-boot``): far past where the interval stops moving.
MAX_N_BOOT = 1_000_000
_BLOCK_ELEMENTS = 1 << 22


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
        ValueError: if ``values`` is empty, ``n_boot`` < 1 or > :data:`MAX_N_BOOT`, or ``confidence`` is not in (0, 1).
    """
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        raise ValueError("bootstrap_ci needs at least one value")
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if n_boot > MAX_N_BOOT:
        raise ValueError(f"n_boot must be at most {MAX_N_BOOT:,}, got {n_boot:,}")
    rng = np.random.default_rng(seed)
    # resamples drawn in blocks of rows (the same stream as one draw): memory stays bounded for any size
    rows = max(1, _BLOCK_ELEMENTS // x.size)
    means = np.concatenate([x[rng.integers(0, x.size, size=(min(rows, n_boot - i), x.size))].mean(axis=1)
                            for i in range(0, n_boot, rows)])
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return float(lo), float(hi)
