"""curves: the logit-log trend recovers a known curve and says how sure it is."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcvbench import curves
from rcvbench.errors import InputError


def _curve(a, b, steps):
    return 1.0 / (1.0 + np.exp(-(a + b * np.log(steps))))


def test_an_exact_curve_is_recovered_and_inverted():
    steps = np.array([100, 300, 1000, 3000, 10000])
    trend = curves.fit_trend(steps, _curve(-6.0, 0.8, steps))
    assert trend.a == pytest.approx(-6.0) and trend.b == pytest.approx(0.8)
    reach = curves.steps_to_reach(trend, 0.5)
    assert reach.steps == pytest.approx(math.exp(6.0 / 0.8))
    assert reach.low == pytest.approx(reach.steps, rel=1e-3)  # no scatter, no doubt
    assert reach.high == pytest.approx(reach.steps, rel=1e-3)


def test_scatter_widens_the_interval_around_the_estimate():
    rng = np.random.default_rng(0)
    steps = np.repeat([250, 1000, 4000], 4)
    noisy = _curve(-6.0, 0.8, steps) + rng.normal(0, 0.03, len(steps))
    reach = curves.steps_to_reach(curves.fit_trend(steps, noisy), 0.9)
    truth = math.exp((math.log(9) + 6.0) / 0.8)
    assert reach.low < reach.steps < reach.high
    assert reach.low < truth < reach.high
    assert reach.high / reach.low > 1.5


def test_a_flat_or_falling_curve_never_reaches():
    trend = curves.fit_trend([100, 1000, 10000], [0.3, 0.29, 0.28])
    assert curves.steps_to_reach(trend, 0.5).steps == math.inf


def test_two_points_fit_but_give_no_interval():
    trend = curves.fit_trend([100, 1000], [0.2, 0.4])
    reach = curves.steps_to_reach(trend, 0.5)
    assert 1000 < reach.steps < math.inf and math.isnan(reach.low)


def test_one_step_count_is_refused():
    with pytest.raises(InputError, match="two or more step counts"):
        curves.fit_trend([100, 100], [0.2, 0.3])
