"""Learning curves: a score against optimizer steps, a fitted trend, and extrapolation.

A learning-curve matrix (``ablations/learning_curve.toml``) trains ED_M for several step
budgets; each budget's end point is one point (steps, score) of a curve. The trend fitted
here is a straight line in logit(score) against log(steps)::

    logit(v) = a + b log(s)          v = VCS (or any score in (0, 1)), s = steps

It is the simplest curve that stays in (0, 1), rises without bound in steps and turns into
a power law 1 - v ~ s^-b near 1. :func:`steps_to_reach` inverts it; its 95 % interval
comes from the fit's parameter covariance (Monte Carlo over (a, b), so the interval is as
wide as the scatter of the points says: with three points it is wide, and says so). It is
an extrapolation from what was measured, not a law; reports print it with the points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rcvbench.errors import InputError

# Scores at exactly 0 or 1 have no logit: they are clipped to this far inside (0, 1).
_EPS = 1e-3


@dataclass(frozen=True)
class Trend:
    """logit(score) = a + b log(steps), fitted to ``n`` points; ``cov`` (2, 2) of (a, b)."""

    a: float
    b: float
    cov: np.ndarray
    n: int

    def predict(self, steps: float | np.ndarray) -> np.ndarray:
        """The trend's score at ``steps`` (any shape)."""
        return _sigmoid(self.a + self.b * np.log(np.asarray(steps, np.float64)))


def _logit(v: np.ndarray) -> np.ndarray:
    v = np.clip(v, _EPS, 1.0 - _EPS)
    return np.log(v / (1.0 - v))


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def fit_trend(steps, scores) -> Trend:
    """Least squares of logit(scores) on log(steps). steps, scores: (P,) with P >= 2 and at
    least two distinct step counts; NaN scores are left out. With P = 2 the covariance is
    infinite (no residual to estimate the scatter from)."""
    s = np.asarray(steps, np.float64)
    v = np.asarray(scores, np.float64)
    if s.shape != v.shape or s.ndim != 1:
        raise InputError(f"fit_trend: steps {s.shape} and scores {v.shape} must be equal (P,)")
    keep = np.isfinite(v) & (s > 0)
    s, v = s[keep], v[keep]
    if len(np.unique(s)) < 2:
        raise InputError("fit_trend: needs scores at two or more step counts")
    x = np.stack([np.ones_like(s), np.log(s)], 1)
    y = _logit(v)
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    dof = len(s) - 2
    if dof > 0:
        sigma2 = float(((y - x @ coef) ** 2).sum()) / dof
        cov = sigma2 * np.linalg.inv(x.T @ x)
    else:
        cov = np.full((2, 2), math.inf)
    return Trend(float(coef[0]), float(coef[1]), cov, len(s))


@dataclass(frozen=True)
class Reach:
    """Steps at which the trend reaches a score: the estimate and a 95 % interval.

    ``steps`` is inf when the trend does not rise (b <= 0); the interval's ends are inf when
    more than 2.5 % of the trends drawn from the fit's uncertainty never reach the score.
    """

    target: float
    steps: float
    low: float
    high: float


def steps_to_reach(trend: Trend, target: float, draws: int = 4000, seed: int = 0) -> Reach:
    """Where ``trend`` crosses ``target`` (in (0, 1)), with a 95 % interval over draws of
    (a, b) from N((a, b), cov)."""
    if not 0.0 < target < 1.0:
        raise InputError(f"steps_to_reach: target {target} must lie in (0, 1)")
    y = float(_logit(np.array(target)))

    def crossing(a, b):
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            return np.where(b > 0, np.exp((y - a) / b), np.inf)

    est = float(crossing(np.array(trend.a), np.array(trend.b)))
    if not np.isfinite(trend.cov).all():
        return Reach(target, est, math.nan, math.nan)
    rng = np.random.default_rng(seed)
    ab = rng.multivariate_normal([trend.a, trend.b], trend.cov, size=draws, method="svd")
    found = np.sort(crossing(ab[:, 0], ab[:, 1]))
    low, high = np.quantile(found, [0.025, 0.975], method="inverted_cdf")
    return Reach(target, est, float(low), float(high))


__all__ = ["Trend", "Reach", "fit_trend", "steps_to_reach"]
