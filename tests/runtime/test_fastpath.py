"""The plain-float fast paths of the hot path give what the numpy formulations give.

Each fast path (limiter, supervisor frame check, sim readings, controller step) is compared
with the array code it replaces, on random input including NaN, inf, clipping and repeats,
so a speed change cannot silently change behaviour.
"""
from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.config import load_payload
from avis.controllers import StepController
from avis.drivers.base import SensorFrame
from avis.drivers.sim.plant import SimulatedPlant
from avis.plant import actuator_points_m, twist_residual_vector
from avis.runtime.limits import ForceLimiter
from avis.runtime.settings import LimitSettings, SupervisorSettings
from avis.runtime.supervisor import FRAME_FAULT, FRAME_OK, Supervisor

DT = 5e-4
LIM = LimitSettings(force_limit_N=20.0, slew_limit_N_per_s=20000.0)  # 10 N per tick
special = st.sampled_from([math.nan, math.inf, -math.inf, 20.0, -20.0, 0.0, -0.0])
force = st.one_of(st.floats(-60, 60), special)
vec4 = st.lists(force, min_size=4, max_size=4)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(a, b, equal_nan=True))


@settings(max_examples=200, deadline=None)
@given(st.lists(vec4, min_size=1, max_size=12))
def test_limiter_float_path_equals_array_path(requests):
    fast, ref = ForceLimiter(LIM, DT), ForceLimiter(LIM, DT)
    for r in requests:
        req = np.array(r)
        a = fast.apply(req).copy()
        b = ref._apply_array(req).copy()
        assert _same(a, b), (r, a, b)
        assert (fast.saturated, fast.slewed) == (ref.saturated, ref.slewed)
        assert _same(np.array(fast.request_peak_N), np.array(ref.request_peak_N))
        assert np.all(np.abs(a) <= LIM.force_limit_N)


def test_limiter_applies_an_unlimited_request_exactly():
    lim = ForceLimiter(LIM, DT)
    lim.apply(np.array([0.1, 0.2, 0.3, 0.7]))
    r = np.array([0.3, 0.1 + 0.2, -0.7, 1e-17])
    assert np.array_equal(lim.apply(r), r)  # not out + (r - out), which can differ in the last bit


def _reference_check(a: np.ndarray, rng_m: float) -> bool:
    """What the array formulation decided: every reading finite and within the range."""
    return bool(np.max(np.abs(a)) <= rng_m)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(st.one_of(st.floats(-400, 400), special), min_size=4, max_size=4), min_size=1,
                max_size=8))
def test_supervisor_range_and_twist_on_floats_match_numpy(rows):
    s = SupervisorSettings()
    pts = actuator_points_m(0.348, 0.300, 0.055)
    sup = Supervisor(s, DT, pts)
    w = twist_residual_vector(pts)
    twist2 = rigid2 = 0.0
    al = min(1.0, DT / s.twist_time_constant_s)
    for k, r in enumerate(rows):
        a = np.array(r, dtype=float)
        status = sup.check_frame(SensorFrame(t_s=k * DT, seq=k, accel_m_per_s2=a), k, k * DT)
        if not _reference_check(a, s.range_fraction * s.sensor_range_m_per_s2):
            assert status == FRAME_FAULT and sup.fault.code in ("sensor_nonfinite", "sensor_range")
            return
        if status == FRAME_FAULT:
            assert sup.fault.code in ("sensor_inconsistent", "sensor_frozen")
            return
        assert status == FRAME_OK
        tw = float(np.dot(w, a))
        twist2 += al * (tw * tw - twist2)
        rigid2 += al * (float(np.dot(a, a)) - tw * tw - rigid2)
        assert math.isclose(sup._twist2, twist2, rel_tol=1e-12, abs_tol=1e-300)
        assert math.isclose(sup._rigid2, rigid2, rel_tol=1e-9, abs_tol=1e-9 * max(1.0, abs(rigid2)))


def test_supervisor_freeze_counts_per_channel_and_resets():
    s = SupervisorSettings()
    sup = Supervisor(s, DT)
    rng = np.random.default_rng(1)
    stuck = 0.01
    first = None
    for k in range(s.freeze_ticks + 5):
        a = 1e-3 * rng.standard_normal(4)
        a[2] = stuck
        if sup.check_frame(SensorFrame(t_s=k * DT, seq=k, accel_m_per_s2=a), k, k * DT) == FRAME_FAULT:
            first = k
            break
    assert first == s.freeze_ticks - 1 and sup.fault.code == "sensor_frozen" and sup.fault.channel == 3


_PLANT: list[SimulatedPlant] = []


def _plant() -> SimulatedPlant:
    if not _PLANT:  # built once: every example overwrites all the state _measure reads
        _PLANT.append(SimulatedPlant(load_payload(), 2000.0, seed=4))
    return _PLANT[0]


@settings(max_examples=100, deadline=None)
@given(st.lists(st.one_of(st.floats(-80, 80), special), min_size=8, max_size=8), st.booleans(),
       st.integers(0, 4095))
def test_sim_readings_fast_path_equals_array_path(clean, quantize, i):
    p = _plant()
    p._quantize = quantize
    p._o8 = np.array(clean)
    p._measure(i)
    fast, fast_ok = p._reading.copy(), p.in_range.copy()
    p._reading[:] = 0.0
    p.in_range[:] = False
    p._measure_array(i)
    assert _same(fast, p._reading) and np.array_equal(fast_ok, p.in_range)


def test_controller_ping_pong_matches_the_state_space_recursion():
    rng = np.random.default_rng(2)
    n = 6
    A = 0.3 * rng.standard_normal((n, n))
    B, C, D = rng.standard_normal((n, 4)), rng.standard_normal((4, n)), rng.standard_normal((4, 4))
    B_w = 0.1 * rng.standard_normal((n, 4))
    ctrl = StepController("t", 2000.0, A, B, C, D, B_w=B_w)
    s = np.zeros(n)
    for k in range(50):
        y = rng.standard_normal(4)
        v_ref = C @ s + D @ y
        s = A @ s + B @ y
        v = ctrl.step(y)
        np.testing.assert_allclose(v, v_ref, rtol=1e-9, atol=1e-9)
        applied = np.clip(v, -0.5, 0.5) if k % 3 else v.copy()
        s = s + B_w @ (applied - v_ref)
        ctrl.applied(applied)
        np.testing.assert_allclose(ctrl.state, s, rtol=1e-9, atol=1e-9)  # rounding only
