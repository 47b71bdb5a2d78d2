"""The quiet-window offset estimate (avis.runtime.offset)."""
from __future__ import annotations

import numpy as np
import pytest

from avis.runtime.offset import OffsetEstimator

RATE = 1000.0
OFFSET = np.array([0.01, -0.02, 0.015, 0.005])


def _feed(est, seconds, t0_tick=0, motion=None):
    n = int(seconds * RATE)
    for k in range(n):
        t = (t0_tick + k) / RATE
        y = OFFSET + (0.0 if motion is None else motion(t))
        est.quiet(y, t0_tick + k)
    return t0_tick + n


def test_the_window_mean_of_a_vibration_is_its_velocity_change_over_the_window():
    """Plate vibration a = A sin(w t): the window's mean acceleration is (v(T) - v(0)) / T, at
    most 2 A / (w T); here 2 * 0.5 / (2 pi 9.05 * 10) = 1.8e-3 m/s^2, so the estimate is within it
    (and not within 1e-5: the bound is what the motion really leaves)."""
    est = OffsetEstimator(RATE, window_s=10.0, settle_s=3.0)
    w = 2 * np.pi * 9.05  # 90.5 periods in the window: the mean does not cancel
    tick = _feed(est, 12.9, motion=lambda t: 0.5 * np.sin(w * t + 0.3))
    assert est.estimate is None  # 3 s settling + 10 s window not yet complete
    _feed(est, 0.2, tick, motion=lambda t: 0.5 * np.sin(w * t + 0.3))
    assert est.estimate is not None
    err = np.abs(est.estimate.offset_m_per_s2 - OFFSET).max()
    assert err <= 2 * 0.5 / (w * 10.0)
    assert err > 1e-5


def test_anything_injected_restarts_the_window_and_freezes_the_last_estimate():
    est = OffsetEstimator(RATE, window_s=2.0, settle_s=1.0)
    tick = _feed(est, 3.0)
    first = est.estimate
    assert first is not None
    np.testing.assert_allclose(first.offset_m_per_s2, OFFSET)
    # an excitation: large motion while busy is never averaged in
    for k in range(int(5 * RATE)):
        est.busy()
    tick += int(5 * RATE)
    assert est.estimate is first
    # after it, 2.9 s quiet is not enough (1 s settling + 2 s window): still the old one
    tick = _feed(est, 2.9, tick, motion=lambda t: 1.0)
    assert est.estimate is first
    tick = _feed(est, 0.2, tick, motion=lambda t: 1.0)
    assert est.estimate is not first
    assert est.estimate.end_tick == tick - int(0.1 * RATE) - 1
    assert est.estimate.age_s(tick, 1 / RATE) == pytest.approx(0.101)


def test_describe_says_whether_an_estimate_was_used():
    est = OffsetEstimator(RATE, window_s=1.0, settle_s=0.5)
    assert "no quiet offset estimate" in est.describe(0)
    assert "1.5 s" in est.describe(0)
    tick = _feed(est, 1.5)
    text = est.describe(tick + 500)
    assert "steady state of the sensor offsets" in text and "0.5 s old" in text and "1.00e-02" in text


@pytest.mark.parametrize("args", [(0.0, 10.0, 3.0), (1000.0, 0.0, 3.0), (1000.0, 10.0, -1.0), (np.nan, 1.0, 1.0)])
def test_bad_settings_are_refused(args):
    with pytest.raises(ValueError):
        OffsetEstimator(*args)
