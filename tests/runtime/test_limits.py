"""Force limits: saturation, slew, ramp to zero."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.runtime.limits import ForceLimiter
from avis.runtime.settings import LimitSettings

DT = 5e-4
LIM = LimitSettings(force_limit_N=20.0, slew_limit_N_per_s=20000.0)  # 10 N per tick


def test_requests_within_both_limits_pass_unchanged():
    lim = ForceLimiter(LIM, DT)
    r = np.array([1.0, -2.0, 3.0, -4.0])
    assert np.array_equal(lim.apply(r), r) and not lim.saturated and not lim.slewed


def test_saturation_clips_and_says_so():
    lim = ForceLimiter(LIM, DT)
    for _ in range(5):
        out = lim.apply(np.array([100.0, -100.0, 5.0, 0.0]))
    assert np.array_equal(out, [20.0, -20.0, 5.0, 0.0]) and lim.saturated and lim.request_peak_N == 100.0


def test_slew_limit_bounds_every_step():
    lim = ForceLimiter(LIM, DT)
    out = lim.apply(np.array([15.0, 0, 0, 0]))
    assert out[0] == 10.0 and lim.slewed
    assert lim.apply(np.array([15.0, 0, 0, 0]))[0] == 15.0


def test_non_finite_request_keeps_the_last_force():
    lim = ForceLimiter(LIM, DT)
    lim.apply(np.array([1.0, 1, 1, 1]))
    out = lim.apply(np.array([np.nan, 0, 0, 0]))
    assert np.array_equal(out, [1.0, 1, 1, 1]) and not np.isfinite(lim.request_peak_N)


def test_ramp_reaches_exact_zero_in_the_ramp_time_linearly():
    lim = ForceLimiter(LIM, DT)
    lim.reset(np.array([20.0, -10.0, 5.0, 0.0]))
    lim.start_ramp(0.02, now_s=1.0)
    seen = [lim.ramp(1.0 + k * DT).copy() for k in range(40)]
    assert np.all(seen[-1] == 0.0) and not lim.ramping
    mags = np.abs(np.array(seen))
    assert np.all(np.diff(mags, axis=0) <= 1e-12)  # never grows
    assert np.allclose(np.diff(mags[:-1, 0]), -0.5)  # 20 N over 40 ticks: 0.5 N per tick


def test_ramp_is_defined_in_seconds_not_ticks():
    """Slow ticks (a link waiting its read timeout) take larger steps: zero on time anyway."""
    lim = ForceLimiter(LIM, DT)
    lim.reset(np.array([20.0, -10.0, 5.0, 0.0]))
    lim.start_ramp(0.02, now_s=0.0)
    half = lim.ramp(0.01 - DT).copy()  # one slow tick, half the ramp time later
    np.testing.assert_allclose(half, [10.0, -5.0, 2.5, 0.0])
    assert lim.ramping
    assert np.all(lim.ramp(0.02 - DT + 1e-12) == 0.0) and not lim.ramping


@settings(max_examples=150, deadline=None)
@given(st.lists(st.lists(st.floats(-1e3, 1e3), min_size=4, max_size=4), min_size=1, max_size=60))
def test_output_always_within_force_and_slew_limits(requests):
    lim = ForceLimiter(LIM, DT)
    prev = np.zeros(4)
    for r in requests:
        out = lim.apply(np.array(r)).copy()
        assert np.all(np.abs(out) <= 20.0 + 1e-12)
        assert np.all(np.abs(out - prev) <= 10.0 + 1e-9)
        prev = out
