"""Step objects: they are the python-control discrete systems they were designed as, run per tick."""
from __future__ import annotations

import functools

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from avis.config import load_payload
from avis.controllers import PassiveController, StepController, design_controllers


@functools.lru_cache(maxsize=1)
def _default_designs():
    return design_controllers(load_payload(None), rate_hz=2000.0)


@pytest.fixture(scope="module")
def designs():
    return _default_designs()


def _as_control(ctrl: StepController) -> control.StateSpace:
    return control.ss(ctrl.A, ctrl.B, ctrl.C, ctrl.D, 1.0 / ctrl.rate_hz)


def _run(ctrl: StepController, U: np.ndarray) -> np.ndarray:
    ctrl.reset()
    return np.array([ctrl.step(u).copy() for u in U])


@pytest.mark.parametrize("name", ["loop_shaping", "pole_placement", "lqg"])
@settings(max_examples=15, deadline=None)
@given(data=st.data())
def test_step_reproduces_forced_response(name, data):
    """Property: for any input sequence the step object equals control.forced_response."""
    designs = _default_designs()
    n = data.draw(st.integers(min_value=2, max_value=60))  # forced_response needs two samples
    U = data.draw(arrays(np.float64, (n, 4), elements=st.floats(-5.0, 5.0, allow_nan=False)))
    ctrl = designs.make(name)
    got = _run(ctrl, U)
    sys = _as_control(ctrl)
    ref = control.forced_response(sys, T=np.arange(n) / ctrl.rate_hz, U=U.T).outputs
    ref = np.atleast_2d(ref).reshape(4, n).T
    scale = max(1.0, float(np.abs(ref).max()))
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * scale)


def test_step_output_is_preallocated(designs):
    ctrl = designs.make("lqg")
    a = ctrl.step(np.ones(4))
    b = ctrl.step(np.zeros(4))
    assert a is b and a.shape == (4,)


def test_reset_restores_zero_state(designs):
    ctrl = designs.make("loop_shaping")
    first = ctrl.step(np.full(4, 0.3)).copy()
    for _ in range(50):
        ctrl.step(np.random.default_rng(0).normal(size=4))
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.state, 0.0)
    np.testing.assert_allclose(ctrl.step(np.full(4, 0.3)), first)


@pytest.mark.parametrize("name", ["loop_shaping", "pole_placement", "lqg"])
def test_initialize_is_bumpless(designs, name):
    """After initialize(f, y) the next output is f (the MIMO designs command rigid-body forces only)."""
    ctrl = designs.make(name)
    f = np.array([1.0, -2.0, 0.5, 1.5])
    y = np.array([0.01, -0.02, 0.0, 0.005])
    if name != "loop_shaping":
        # Observer designs never command the twist pattern (+,-,+,-), which moves no rigid-body
        # coordinate; remove it from the target.
        w = np.array([1.0, -1.0, 1.0, -1.0]) / 2
        f = f - (w @ f) * w
    ctrl.initialize(f, y)
    np.testing.assert_allclose(ctrl.step(y), f, atol=1e-6 * np.abs(f).max())


@pytest.mark.parametrize("name", ["loop_shaping", "pole_placement", "lqg"])
def test_initialize_starts_on_a_trajectory_that_keeps_the_force(designs, name):
    """After initialize(f, y) the first output (input y) is f and the next 19 (no further
    input: what follows is the response to whatever comes) stay within 1 % of |f| (2 % for the
    observer designs, whose estimates settle at their own poles); a state that only reproduces f on
    the first output (minimum norm, C s = f - D y) swings by tenths of a newton."""
    ctrl = designs.make(name)
    f = np.array([1.0, -2.0, 0.5, 1.5])
    y = np.array([0.01, -0.02, 0.0, 0.005])
    if name != "loop_shaping":
        w = np.array([1.0, -1.0, 1.0, -1.0]) / 2
        f = f - (w @ f) * w
    inputs = [y] + [np.zeros(4)] * 19

    def run() -> np.ndarray:
        return np.array([ctrl.step(u).copy() for u in inputs])

    ctrl.initialize(f, y)
    outs = run()
    np.testing.assert_allclose(outs[0], f, atol=1e-6 * np.abs(f).max())
    tol = (0.01 if name == "loop_shaping" else 0.02) * np.abs(f).max()
    assert np.abs(outs - f).max() <= tol
    # the minimum-norm state for comparison: same first output, then far off
    s = np.zeros(ctrl.n_states)
    free = np.ones(ctrl.n_states, dtype=bool)
    if ctrl.held_force_states is not None:
        s[ctrl.held_force_states] = f
        free[ctrl.held_force_states] = False
    s[free] = np.linalg.lstsq(ctrl.C[:, free], f - ctrl.D @ y - ctrl.C @ s, rcond=None)[0]
    ctrl.reset()
    ctrl.load_state(s)
    naive = run()
    assert np.abs(naive - f).max() > 10 * np.abs(outs - f).max()


@pytest.mark.parametrize("name", ["loop_shaping", "pole_placement", "lqg"])
def test_initialize_with_an_offset_starts_in_its_steady_state(designs, name):
    """Superposition: started with offset y_o, the controller fed y_o + e gives K(1) y_o plus what
    it gives for e started without one (initialize(f - K(1) y_o, e_0)). For loop shaping K(1) = 0
    (its offset high-pass): the offset makes no force at all, where started without it the
    0.02 Hz high-pass and leak see it as a step and the force grows by newtons."""
    ctrl = designs.make(name)
    f = np.array([1.0, -2.0, 0.5, 1.5])
    if name != "loop_shaping":
        w = np.array([1.0, -1.0, 1.0, -1.0]) / 2
        f = f - (w @ f) * w
    y_o = np.array([0.01, -0.02, 0.015, 0.005])
    e = np.random.default_rng(3).normal(scale=1e-3, size=(4000, 4))
    ctrl.initialize(f, y_o + e[0], y_o)
    got = np.array([ctrl.step(y_o + ek).copy() for ek in e])
    n = ctrl.n_states
    s_o = np.linalg.solve(np.eye(n) - ctrl.A, ctrl.B @ y_o)
    K1 = ctrl.C @ s_o + ctrl.D @ y_o
    if name == "loop_shaping":
        assert np.abs(K1).max() < 1e-6
    ctrl.reset()
    ctrl.initialize(f - K1, e[0])
    ref = np.array([ctrl.step(ek).copy() for ek in e]) + K1
    np.testing.assert_allclose(got[0], f, atol=1e-6 * np.abs(f).max())
    np.testing.assert_allclose(got, ref, atol=1e-6 * np.abs(f).max())
    # without the offset in the start state the offset is a step: 2 s later newtons apart
    ctrl.reset()
    ctrl.initialize(f, y_o + e[0])
    naive = np.array([ctrl.step(y_o + ek).copy() for ek in e])
    if name == "loop_shaping":
        assert np.abs(naive - got).max() > 1.0


def test_initialize_ignores_an_offset_an_integrator_has_no_steady_state_for():
    """A pure integrator (eigenvalue 1) has no steady state for a constant input: the offset is
    ignored and the start is the plain bumpless one."""
    A = np.eye(4)
    B = np.eye(4) / 2000.0
    ctrl = StepController("integrator", 2000.0, A, B, np.eye(4), np.zeros((4, 4)))
    f = np.array([1.0, 2.0, 3.0, 4.0])
    ctrl.initialize(f, np.full(4, 0.1), np.full(4, 0.1))
    np.testing.assert_allclose(ctrl.state, f)


def test_observer_initialize_writes_held_force(designs):
    ctrl = designs.make("pole_placement")
    f = np.array([0.5, 0.5, 0.5, 0.5])
    ctrl.initialize(f)
    np.testing.assert_allclose(ctrl.state[-4:], f)


def test_applied_feeds_the_delay_register(designs):
    """For the observer designs the state's last four entries are the force held next tick."""
    ctrl = designs.make("lqg")
    ctrl.step(np.full(4, 0.1))
    applied = np.array([0.2, -0.1, 0.0, 0.3])
    ctrl.applied(applied)
    np.testing.assert_allclose(ctrl.state[-4:], applied)


def _saturated_run(ctrl: StepController, limit: float, n: int, y_amp: float) -> np.ndarray:
    """Push the controller into saturation, then release; return the unsaturated output after."""
    ctrl.reset()
    for _ in range(n):
        v = ctrl.step(np.full(4, y_amp))
        ctrl.applied(np.clip(v, -limit, limit))
    out = []
    for _ in range(400):
        out.append(ctrl.step(np.zeros(4)).copy())
    return np.array(out)


def test_antiwindup_loop_shaping_recovers_faster():
    """With the applied force fed back the loop-shaping state stays near what was applied."""
    ds = design_controllers(load_payload(None), rate_hz=2000.0)
    limit = 0.05
    with_aw = _saturated_run(ds.make("loop_shaping"), limit, 2000, 1.0)
    plain = ds.make("loop_shaping")
    plain.reset()
    for _ in range(2000):
        plain.step(np.full(4, 1.0))
    without = np.array([plain.step(np.zeros(4)).copy() for _ in range(400)])
    # Without anti-windup the state carries the whole unsaturated force into the release.
    assert np.abs(with_aw[0]).max() < 0.3 * np.abs(without[0]).max()


def test_force_limit_clips_and_runs_antiwindup(designs):
    ctrl = designs["loop_shaping"].make(force_limit_N=0.05)
    for _ in range(100):
        v = ctrl.step(np.full(4, 5.0))
    assert np.all(np.abs(v) <= 0.05 + 1e-15)


def test_mask_forbids_reading_lost_channel():
    A, B, C, D = np.eye(1) * 0.5, np.ones((1, 4)), np.ones((4, 1)), np.zeros((4, 4))
    with pytest.raises(ValueError, match="lost"):
        StepController("x", 1000.0, A, B, C, D, sensor_mask=np.array([True, False, True, True]))


def test_bad_matrices_refused():
    with pytest.raises(ValueError, match="shapes"):
        StepController("x", 1000.0, np.eye(2), np.ones((2, 3)), np.ones((4, 2)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="non-finite"):
        StepController("x", 1000.0, np.eye(1) * np.nan, np.ones((1, 4)), np.ones((4, 1)), np.zeros((4, 4)))


def test_passive_controller_is_zero_with_same_interface():
    ctrl = PassiveController(2000.0)
    out = ctrl.step(np.ones(4))
    assert out is ctrl.step(np.full(4, 3.0))
    np.testing.assert_array_equal(out, 0.0)
    ctrl.applied(np.ones(4))
    ctrl.initialize(np.ones(4))
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.step(np.ones(4)), 0.0)
    assert ctrl.name == "passive" and ctrl.rate_hz == 2000.0 and ctrl.sensor_mask.all()


def test_make_passive_and_unknown(designs):
    assert isinstance(designs.make("passive"), PassiveController)
    from avis.controllers import DesignError
    with pytest.raises(DesignError, match="no design named"):
        designs.make("h_infinity")


@pytest.mark.parametrize("name", ["loop_shaping", "lqg"])
def test_internal_limit_equals_runtime_limit(designs, name):
    """step with force_limit_N behaves exactly like step + clip + applied by the runtime."""
    a = designs[name].make(force_limit_N=0.02)
    b = designs.make(name)
    rng = np.random.default_rng(3)
    for _ in range(300):
        y = rng.normal(scale=0.5, size=4)
        va = a.step(y).copy()
        vb = np.clip(b.step(y), -0.02, 0.02)
        b.applied(vb)
        np.testing.assert_allclose(va, vb, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a.state, b.state, rtol=1e-12, atol=1e-15)
