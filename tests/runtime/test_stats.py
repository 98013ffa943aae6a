"""THE bootstrap CI (``ldvrl_runtime.stats.bootstrap_ci``): exact values where the bootstrap distribution is known
by hand, and coverage calibrated on a known distribution (a 90% interval labelled 95% fails here)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ldvrl_runtime.stats import bootstrap_ci

#: Coverage calibration: K samples of size N of a Bernoulli(P); each gets its interval, we count how many hold P.
K, N, P = 1000, 60, 0.4


def coverage(confidence: float | None) -> float:
    """Fraction of the K intervals (seeded data and seeded resampling) that contain the true mean P."""
    rng = np.random.default_rng(2024)
    hits = 0
    for k in range(K):
        x = (rng.random(N) < P).astype(np.float64)
        kw = {} if confidence is None else {"confidence": confidence}
        lo, hi = bootstrap_ci(x, n_boot=1000, seed=k, **kw)
        hits += lo <= P <= hi
    return hits / K


def binomial_tolerance(level: float) -> float:
    """Three standard errors of a coverage fraction estimated from K intervals: 3 * sqrt(c (1 - c) / K).

    0.95: 3 * sqrt(0.95 * 0.05 / 1000) = 0.0207; 0.90: 3 * sqrt(0.9 * 0.1 / 1000) = 0.0285. A 90% interval
    reported as 95% covers ~0.90, 0.05 = 7 standard errors below 0.95: far outside the band.
    (The percentile bootstrap's own small-sample bias at N = 60 is measured at < 0.005 over 2000 intervals.)
    """
    return 3.0 * math.sqrt(level * (1.0 - level) / K)


def test_the_default_interval_covers_95_percent_of_the_time():
    c = coverage(None)  # the default confidence: what `evaluate` and `ldvrl-run` report as "95% CI"
    assert abs(c - 0.95) <= binomial_tolerance(0.95), c


def test_an_asked_for_90_percent_interval_covers_90_percent_of_the_time():
    c = coverage(0.90)  # the confidence argument is honoured, not fixed
    assert abs(c - 0.90) <= binomial_tolerance(0.90), c


def test_two_point_sample_gives_the_hand_computed_percentiles():
    # Resampling [0, 1] twice: mean 0 w.p. 1/4, 0.5 w.p. 1/2, 1 w.p. 1/4 (cumulative 0.25, 0.75, 1).
    # 95%: the 2.5% and 97.5% quantiles are 0 (0.025 < 0.25) and 1 (0.975 > 0.75).
    assert bootstrap_ci([0.0, 1.0], n_boot=20_000) == (0.0, 1.0)
    # 40%: the 30% and 70% quantiles both fall in the 0.5 mass (0.25 < 0.3 and 0.7 < 0.75).
    assert bootstrap_ci([0.0, 1.0], n_boot=20_000, confidence=0.4) == (0.5, 0.5)
    # 60%: 20% quantile in the 0 mass (0.2 < 0.25), 80% in the 1 mass (0.8 > 0.75).
    assert bootstrap_ci([0.0, 1.0], n_boot=20_000, confidence=0.6) == (0.0, 1.0)


def test_a_constant_sample_and_a_single_value_have_a_zero_width_interval():
    assert bootstrap_ci([1.0, 1.0, 1.0]) == (1.0, 1.0)
    assert bootstrap_ci([0.25]) == (0.25, 0.25)


def test_the_width_follows_the_binomial_standard_error():
    # 400 values, half ones: the mean's SE is sqrt(0.25 / 400) = 0.025; a 95% interval is ~2 * 1.96 * 0.025 = 0.098
    # wide (a 90% one 2 * 1.645 * 0.025 = 0.082); bootstrap noise at 10,000 resamples is < 0.003.
    x = np.tile([0.0, 1.0], 200)
    lo, hi = bootstrap_ci(x)
    assert 0.092 <= hi - lo <= 0.104
    assert lo < 0.5 < hi and abs((lo + hi) / 2 - 0.5) <= 0.005


def test_the_seed_makes_it_reproducible():
    x = np.random.default_rng(0).normal(5.0, 1.0, 30)
    assert bootstrap_ci(x, seed=1) == bootstrap_ci(x, seed=1)
    assert bootstrap_ci(x, seed=1) != bootstrap_ci(x, seed=2)


@pytest.mark.parametrize("kwargs, match", [
    ({"values": []}, "at least one value"),
    ({"values": [1.0], "n_boot": 0}, "n_boot must be >= 1, got 0"),
    ({"values": [1.0], "confidence": 1.0}, r"confidence must be in \(0, 1\), got 1.0"),
    ({"values": [1.0], "confidence": 0.0}, r"confidence must be in \(0, 1\), got 0.0"),
])
def test_bad_arguments_name_the_value(kwargs, match):
    rest = {k: v for k, v in kwargs.items() if k != "values"}  # not pop: the parameter dict is shared across runs
    with pytest.raises(ValueError, match=match):
        bootstrap_ci(kwargs["values"], **rest)
