"""The compiled hot-path kernels (avis._kernels) against the Python code they mirror.

Every user binds its kernel when it is constructed, so each test builds one object with the
kernels and one with ``avis.kernels.compiled`` set to None (the pure-Python path a machine
without a compiler runs) and feeds both the same inputs.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis import kernels
from avis.config import load_payload
from avis.controllers.step import StepController
from avis.drivers.sim.plant import SimulatedPlant
from avis.drivers.sim.settings import FloorSettings, SimSettings
from avis.runtime.limits import ForceLimiter
from avis.runtime.recorder import Recorder
from avis.runtime.session import join_session, read_session
from avis.runtime.settings import LimitSettings

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(kernels.compiled is None, reason=kernels.describe())


def _pure(monkeypatch, build):
    """``build()`` with the kernels switched off (restored afterwards)."""
    with kernels.disabled():
        obj = build()
    assert kernels.compiled is not None
    return obj


# -- plant ------------------------------------------------------------------------------------
@pytest.mark.parametrize("sim", [SimSettings(), SimSettings(quantize=False, noise_m_per_s2_rms=0.0),
                                 SimSettings(floor=FloorSettings(kind="none"))], ids=["adc", "exact", "no-floor"])
def test_plant_step_matches_the_numpy_step(monkeypatch, sim):
    cfg = load_payload()
    fast = SimulatedPlant(cfg, 2000.0, settings=sim, seed=7)
    ref = _pure(monkeypatch, lambda: SimulatedPlant(cfg, 2000.0, settings=sim, seed=7))
    assert fast._kern is not None and ref._kern is None
    rng = np.random.default_rng(1)
    # Forces up to twice the amplifier limit (saturation), across a noise/floor block refill.
    forces = rng.normal(0.0, 0.6, (5000, 4)) * fast.saturation_N
    for f in forces:
        a1, b1 = fast.step(f)
        a2, b2 = ref.step(f)
        # The products sum in another order than BLAS: equal to rounding; the ADC step hides it.
        np.testing.assert_allclose(a1, a2, rtol=1e-12, atol=1e-12)  # m/s^2, readings ~1
        np.testing.assert_allclose(b1, b2, rtol=1e-12, atol=1e-12)
        assert np.array_equal(fast.in_range, ref.in_range)
    np.testing.assert_allclose(fast.state, ref.state, rtol=1e-9, atol=1e-15)
    assert fast.n == ref.n == len(forces)


def test_plant_out_of_range_and_nan_readings_take_the_clipping_path(monkeypatch, tmp_path):
    text = (REPO / "config" / "default.yaml").read_text()
    assert "range_m_per_s2: 20\n" in text
    small = tmp_path / "small_range.yaml"  # a +-2 mm/s^2 accelerometer: full force overranges it
    small.write_text(text.replace("range_m_per_s2: 20\n", "range_m_per_s2: 0.002\n"))
    cfg = load_payload(small)
    fast = SimulatedPlant(cfg, 2000.0, seed=2)
    ref = _pure(monkeypatch, lambda: SimulatedPlant(cfg, 2000.0, seed=2))
    big = np.array([1.0, -1.0, 1.0, -1.0]) * fast.saturation_N
    for k in range(30):
        fast.step(big * (-1) ** k)
        ref.step(big * (-1) ** k)
        np.testing.assert_array_equal(fast.in_range, ref.in_range)
        np.testing.assert_allclose(fast.accel_m_per_s2, ref.accel_m_per_s2, rtol=1e-12, atol=1e-12)
    assert not np.all(fast.in_range)
    np.testing.assert_array_equal(fast.in_range, ref.in_range)
    assert np.all(np.abs(fast.accel_m_per_s2) <= fast.range_m_per_s2)
    fast.step(np.array([np.nan, 0.0, 0.0, 0.0]))  # NaN passes the saturation, as in numpy
    ref.step(np.array([np.nan, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(fast.in_range, ref.in_range)
    np.testing.assert_array_equal(np.isnan(fast.accel_m_per_s2), np.isnan(ref.accel_m_per_s2))


def test_plant_takes_any_four_numbers_as_the_numpy_path_does():
    p = SimulatedPlant(load_payload(), 2000.0, seed=1)
    p.step([0.1, 0.2, 0.3, 0.4])
    p.step(np.array([1, 2, 3, 4], dtype=np.int32))
    p.step(np.arange(8.0)[::2])  # not contiguous
    assert p.n == 3


# -- controller -------------------------------------------------------------------------------
def _controller(n: int, seed: int, **kw) -> StepController:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    return StepController("k", 2000.0, A, rng.normal(size=(n, 4)), rng.normal(size=(4, n)), rng.normal(size=(4, 4)),
                          B_w=rng.normal(size=(n, 4)) * 0.1, **kw)


@pytest.mark.parametrize("n,limit", [(1, None), (6, None), (12, 0.5)])
def test_controller_step_matches_the_numpy_step(monkeypatch, n, limit):
    fast = _controller(n, 3, force_limit_N=limit)
    ref = _pure(monkeypatch, lambda: _controller(n, 3, force_limit_N=limit))
    assert fast._kern is not None and ref._kern is None
    ys = np.random.default_rng(4).normal(size=(500, 4))
    for k, y in enumerate(ys):
        v1, v2 = fast.step(y), ref.step(y)
        np.testing.assert_allclose(v1, v2, rtol=1e-10, atol=1e-12)
        if k % 3 == 0:  # anti-windup on every third tick
            a = np.clip(v1, -0.2, 0.2)
            fast.applied(a.copy())
            ref.applied(a.copy())
    np.testing.assert_allclose(fast.state, ref.state, rtol=1e-10, atol=1e-12)


def test_controller_step_accepts_a_non_contiguous_input():
    c = _controller(3, 1)
    y = np.arange(8.0)[::2]
    assert np.allclose(c.step(y), c.D @ y)


def test_kernel_refuses_mismatched_buffers_with_a_clear_error():
    with pytest.raises(ValueError, match="M must have 64 elements"):
        kernels.compiled.ss_new(np.zeros((3, 3)), np.zeros(8), np.zeros(8), np.zeros(4))
    with pytest.raises(TypeError, match="float64"):
        kernels.compiled.ss_new(np.zeros((8, 8)), np.zeros(8, dtype=np.float32), np.zeros(8), np.zeros(4))
    with pytest.raises(ValueError, match="column offsets"):
        kernels.compiled.rec_new(np.zeros((4, 5)), 5, 1, 5, -1, 9, 3)


# -- limiter ----------------------------------------------------------------------------------
finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
anything = st.one_of(finite, st.just(np.nan), st.just(np.inf), st.just(-np.inf), st.just(1e308))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(anything, min_size=4, max_size=4), min_size=1, max_size=8),
       st.floats(min_value=0.1, max_value=50.0), st.floats(min_value=1e3, max_value=1e5))
def test_limiter_is_bit_for_bit_the_plain_float_path(requests, limit_N, slew_N_per_s):
    lims = LimitSettings(force_limit_N=limit_N, slew_limit_N_per_s=slew_N_per_s)
    fast = ForceLimiter(lims, 5e-4)
    ref = ForceLimiter(lims, 5e-4)
    ref._limit = None  # (same object otherwise; constructed the same way)
    for r in requests:
        r = np.array(r)
        o1, o2 = fast.apply(r).copy(), ref.apply(r).copy()
        assert np.array_equal(o1, o2)
        assert (fast.saturated, fast.slewed) == (ref.saturated, ref.slewed)
        assert fast.request_peak_N == ref.request_peak_N or (np.isnan(fast.request_peak_N)
                                                             and np.isnan(ref.request_peak_N))
    assert (fast.saturated_ticks, fast.slewed_ticks) == (ref.saturated_ticks, ref.slewed_ticks)


# -- recorder ---------------------------------------------------------------------------------
@pytest.mark.parametrize("has_base", [True, False])
def test_recorder_rows_are_the_same_with_and_without_the_kernel(tmp_path, monkeypatch, has_base):
    rng = np.random.default_rng(5)
    rows = [(k, rng.normal(size=4), rng.normal(size=4), None if k % 5 == 0 else rng.normal(size=4),
             rng.normal(size=4), float(k % 2), k + 1) for k in range(300)]
    recs = []
    for name, build in (("fast", lambda d: Recorder(d, 2000.0, has_base, {}, prefix="r", writer="thread")),
                        ("ref", lambda d: _pure(monkeypatch, lambda: Recorder(d, 2000.0, has_base, {}, prefix="r",
                                                                               writer="thread")))):
        rec = build(tmp_path / name)
        assert (rec._kern is None) == (name == "ref")
        for k, u, y, b, e, fault, seq in rows:
            rec.push(k, u, y, b, e, fault, seq)
        rec.push(300, [1, 2, 3, 4], [0, 0, 0, 0], None, np.zeros(4, dtype=np.float32), 0.0, 301)  # converted
        rec.close()
        t, cols = join_session(read_session(tmp_path / name))
        recs.append(np.column_stack([t] + [cols[c] for c in sorted(cols)]))
    a, b = recs
    assert a.shape == b.shape and a.shape[0] == 301
    np.testing.assert_array_equal(a, b)


# -- recording text ---------------------------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=3, max_size=3),
                min_size=1, max_size=20),
       st.tuples(st.integers(1, 17), st.integers(1, 17), st.integers(1, 17)))
def test_format_rows_is_the_text_of_python_percent_formatting(rows, precisions):
    block = np.array(rows, dtype=float)
    line = ",".join(f"%.{p}g" for p in precisions) + "\n"
    assert kernels.compiled.format_rows(block, precisions) == (line * len(rows)) % tuple(block.ravel().tolist())


def test_format_rows_refuses_a_block_that_does_not_match_the_columns():
    with pytest.raises(ValueError, match="3 columns"):
        kernels.compiled.format_rows(np.zeros((2, 4)), (9, 9, 9))
    with pytest.raises(ValueError, match="precisions"):
        kernels.compiled.format_rows(np.zeros((2, 2)), (9, 0))
