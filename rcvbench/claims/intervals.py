"""The statistics: the mean of paired differences with its interval (:func:`mean_interval`)
and the side of 0 an interval lies on (:func:`side`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rcvbench.claims.claim import (
    BOOTSTRAP_MIN_N,
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    CONFIDENCE,
)

# --- statistics ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Interval:
    """The mean of ``n`` paired differences and its interval (None without one)."""

    mean: float | None
    lo: float | None
    hi: float | None
    n: int
    method: str
    confidence: float


def mean_interval(diffs: Any, confidence: float = CONFIDENCE) -> Interval:
    """Mean of ``diffs`` ((n,) paired differences) with its ``confidence`` interval: paired
    bootstrap percentile (n >= BOOTSTRAP_MIN_N), paired Student-t (2 <= n < that), none
    (n < 2)."""
    import numpy as np

    d = np.asarray(diffs, dtype=np.float64)
    n = len(d)
    if n == 0:
        return Interval(None, None, None, 0, "no pairs", confidence)
    mean = float(d.mean())
    if n < 2:
        return Interval(mean, None, None, 1, "one pair: no interval", confidence)
    alpha = 1.0 - confidence
    if n < BOOTSTRAP_MIN_N:
        from scipy import stats

        half = float(stats.t.ppf(1 - alpha / 2, n - 1) * d.std(ddof=1) / math.sqrt(n))
        return Interval(mean, mean - half, mean + half, n, "paired t", confidence)
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = d[rng.integers(0, n, size=(BOOTSTRAP_RESAMPLES, n))].mean(axis=1)
    lo, hi = np.quantile(means, [alpha / 2, 1 - alpha / 2])
    method = f"paired bootstrap ({BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED})"
    return Interval(mean, float(lo), float(hi), n, method, confidence)


def side(iv: Interval, higher_is_better: bool) -> int:
    """+1 when the interval lies wholly on the claimed side of 0, -1 wholly on the other,
    0 when it holds 0 (or there is none)."""
    if iv.lo is None or iv.hi is None:
        return 0
    sign = 1 if higher_is_better else -1
    lo, hi = sorted((sign * iv.lo, sign * iv.hi))
    return 1 if lo > 0 else -1 if hi < 0 else 0
