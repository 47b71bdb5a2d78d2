"""Each switchable effect of the simulated plant shows its physical signature."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
import scipy.signal

from avis.config import load_payload
from avis.drivers.sim import (
    ActuatorGain, ActuatorLag, ComOffset, CoulombFriction, CubicStiffness, FloorSettings, PlateFlex, SensorGain,
    SensorHighpass, SimSettings, SimulatedPlant, TimeDelay,
)
from avis.plant import G_sys, TWIST_PATTERN

CFG = load_payload()
RATE = 2000.0
QUIET = SimSettings(floor=FloorSettings(kind="none"), noise_m_per_s2_rms=0.0, quantize=False)
F = np.array([2.0, 5.0, 9.0, 20.0, 50.0, 100.0])
H0 = SimulatedPlant(CFG, RATE, QUIET).frf(F)[:, :4]


def frf_with(*effects, freqs=F, rate=RATE):
    return SimulatedPlant(CFG, rate, QUIET.with_effects(*effects)).frf(freqs)[:, :4]


def combos(H):
    """FRF in sensor combinations (heave, two tilts, twist) for force patterns of the same kind."""
    P = np.array([[1, 1, 1, 1], [-1, -1, 1, 1], [1, -1, -1, 1], TWIST_PATTERN], dtype=float) / 4
    return np.einsum("ci,fij,dj->fcd", P, H, P * 4)


@pytest.mark.parametrize("tau_s", [0.00013, 0.0013, 0.0021])
def test_time_delay_phase_is_linear_in_frequency(tau_s):
    """Any delay, fractions of a sample included: H_delay / H = exp(-j w tau).

    Up to the staircase's images: a fractional shift moves the force steps against the readings'
    averaging window, which leaves O((w T)^2) in the sampled ratio."""
    r = frf_with(TimeDelay(tau_s)) / H0
    expected = np.exp(-2j * np.pi * F * tau_s)[:, None, None]
    wT = 2 * np.pi * F / RATE
    assert (np.abs(r - expected).max(axis=(1, 2)) < wT**2 / 2 + 5e-4).all()
    # Fitted slope of the unwrapped phase: the delay itself.
    ph = np.unwrap(np.angle(r[:5, 0, 0]))
    assert -np.polyfit(2 * np.pi * F[:5], ph, 1)[0] == pytest.approx(tau_s, rel=1e-2)


@pytest.mark.parametrize("tau_s", [0.00013, 0.0004, 0.0013])
def test_time_delay_stepping_matches_the_exact_sampled_frf(tau_s):
    """The sample-by-sample path (ring of past forces, split interval) against frf(), for
    delays shorter and longer than one sample."""
    p = SimulatedPlant(CFG, RATE, QUIET.with_effects(TimeDelay(tau_s)))
    n = int(RATE * 10)
    t = np.arange(n) / RATE
    for f0 in (9.0, 80.0):
        p.reset()
        u = np.zeros((n, 4))
        u[:, 0] = np.sin(2 * np.pi * f0 * t)
        y, _ = p.run(u)
        keep = t >= 6.0
        e = np.exp(-2j * np.pi * f0 * t[keep])
        measured = (y[keep] * e[:, None]).mean(axis=0) / (u[keep, 0] * e).mean()
        np.testing.assert_allclose(measured, p.frf([f0])[0, :4, 0], rtol=1e-3)


def test_time_delay_in_the_time_domain_shifts_a_slow_signal():
    u = np.zeros((4000, 4))
    t = np.arange(4000) / RATE
    u[:, 0] = np.sin(2 * np.pi * 3.0 * t)
    y0, _ = SimulatedPlant(CFG, RATE, QUIET).run(u)
    yd, _ = SimulatedPlant(CFG, RATE, QUIET.with_effects(TimeDelay(0.003))).run(u)
    np.testing.assert_allclose(yd[6:, 0], y0[:-6, 0], atol=1e-12)  # 3 ms = 6 samples exactly


def test_actuator_lag_rolls_off_like_first_order():
    fc = 60.0
    f = np.array([6.0, 30.0, 60.0, 120.0])
    r = frf_with(ActuatorLag(fc), freqs=f) / SimulatedPlant(CFG, RATE, QUIET).frf(f)[:, :4]
    lag = 1 / (1 + 1j * f / fc)
    np.testing.assert_allclose(r[:, 1, 1], lag, rtol=0.02)
    assert 20 * np.log10(abs(r[2, 1, 1])) == pytest.approx(-3.01, abs=0.1)
    assert np.degrees(np.angle(r[2, 1, 1])) == pytest.approx(-45, abs=1.0)


def test_sensor_highpass_acts_at_the_low_end():
    fc = 2.0
    r = frf_with(SensorHighpass(fc)) / H0
    hp = (1j * F / fc) / (1 + 1j * F / fc)
    np.testing.assert_allclose(r[:, 2, 0], hp, rtol=2e-3)
    assert abs(r[-1, 0, 0]) > 0.999  # nothing left at 100 Hz


def test_plate_flex_shows_only_in_the_twist_combination():
    f = np.linspace(100, 300, 401)
    H = frf_with(PlateFlex(220.0, 0.02), freqs=f)
    Hr = SimulatedPlant(CFG, RATE, QUIET).frf(f)[:, :4]
    C, Cr = combos(H), combos(Hr)
    twist = np.abs(C[:, 3, 3])
    assert f[np.argmax(twist)] == pytest.approx(220.0, abs=1.0)
    assert twist.max() > 50 * np.abs(Cr[:, 3, 3]).max() + 1e-3  # a rigid plate shows no twist
    # Heave, pitch and roll are untouched (symmetric plate: the twist mode is orthogonal).
    np.testing.assert_allclose(C[:, :3, :3], Cr[:, :3, :3], atol=1e-9 * np.abs(Cr).max())
    # Excited by the twist pattern of forces, not by the rigid ones.
    assert np.abs(C[:, 3, :3]).max() < 1e-9 * twist.max()


def test_plate_flex_frequency_below_the_supports_is_refused():
    with pytest.raises(ValueError, match="below the twist frequency"):
        SimulatedPlant(CFG, RATE, QUIET.with_effects(PlateFlex(5.0, 0.02)))


@pytest.mark.parametrize("channel", [1, 3])
def test_sensor_gain_scales_one_row(channel):
    r = frf_with(SensorGain(channel, 1.07)) / H0
    expected = np.ones(4)
    expected[channel - 1] = 1.07
    np.testing.assert_allclose(r, np.broadcast_to(expected[None, :, None], r.shape), rtol=1e-9)


@pytest.mark.parametrize("channel", [2, 4])
def test_actuator_gain_scales_one_column(channel):
    r = frf_with(ActuatorGain(channel, 0.9)) / H0
    expected = np.ones(4)
    expected[channel - 1] = 0.9
    np.testing.assert_allclose(r, np.broadcast_to(expected[None, None, :], r.shape), rtol=1e-9)


def test_com_offset_couples_heave_and_tilt_like_the_mass_matrix():
    H = frf_with(ComOffset(0.03, -0.02))
    C, C0 = combos(H), combos(H0)
    # Nominal: a heave force pattern gives no tilt; with the offset it does.
    assert np.abs(C0[:, 1:3, 0]).max() < 1e-9 * np.abs(C0[:, 0, 0]).max()
    assert np.abs(C[:, 1:3, 0]).max() > 0.05 * np.abs(C[:, 0, 0]).max()
    # And it is exactly the seed model (eq. 21 with the CoM term) with that centre of mass.
    true = CFG.table.with_(com_x_m=0.03, com_y_m=-0.02)
    G = G_sys(true, F) * np.exp(-2j * np.pi * F / RATE)[:, None, None]
    np.testing.assert_allclose(H, G, rtol=2e-3, atol=1e-4 * np.abs(G).max())


def _static_heave(effect_settings, force_N):
    p = SimulatedPlant(CFG, RATE, effect_settings)
    ramp = np.minimum(np.arange(int(RATE * 3)) / (RATE * 2), 1.0)  # quasi-static: no ringing
    p.run(force_N * ramp[:, None] * np.ones(4))
    return p.state[0]


def test_cubic_spring_static_deflection_solves_the_cubic():
    k3 = 2e9
    st = QUIET.with_effects(CubicStiffness(k3))
    k, ka = CFG.table.mean_spring_stiffness_N_per_m, CFG.table.actuator_stiffness_N_per_m
    for force in (3.0, 15.0):
        z = _static_heave(st, force)
        # Pure heave: every spring and actuator deflects by z: k z + k3 z^3 + ka z = F.
        root = scipy.optimize.brentq(lambda d: (k + ka) * d + k3 * d**3 - force, 0, 1)
        assert z == pytest.approx(root, rel=1e-3)
    assert _static_heave(st, 15.0) < _static_heave(QUIET, 15.0)  # hardening: less deflection


def _heave_peak_hz(settings, level_N, seconds=12.0, seed=1):
    p = SimulatedPlant(CFG, RATE, settings, seed=seed)
    u = np.random.default_rng(seed).standard_normal((int(RATE * seconds), 1)) * level_N * np.ones(4)
    y, _ = p.run(u)
    f, Puy = scipy.signal.csd(u[:, 0], y.mean(axis=1), fs=RATE, nperseg=4096)
    _, Puu = scipy.signal.welch(u[:, 0], fs=RATE, nperseg=4096)
    H = np.abs(Puy / Puu)
    sel = (f > 5) & (f < 20)
    return f[sel][np.argmax(H[sel])], H[sel].max()


def test_cubic_spring_stiffens_with_level():
    st = QUIET.with_effects(CubicStiffness(1e11))
    f_low, _ = _heave_peak_hz(st, 0.5)
    f_high, _ = _heave_peak_hz(st, 8.0)
    f_lin, _ = _heave_peak_hz(QUIET, 8.0)
    assert f_low == pytest.approx(f_lin, abs=0.3)
    assert f_high > f_low + 0.9  # two frequency lines up


def test_friction_damps_more_at_low_level():
    st = QUIET.with_effects(CoulombFriction(0.1))
    _, peak_low = _heave_peak_hz(st, 1.0)
    _, peak_high = _heave_peak_hz(st, 8.0)
    _, peak_lin = _heave_peak_hz(QUIET, 1.0)
    # Resonant gain relative to the linear plant: dry friction removes more at low level
    # (equivalent viscous damping ~ F_c / velocity amplitude).
    assert peak_low < 0.5 * peak_high
    assert peak_high < 0.9 * peak_lin


def test_friction_free_decay_is_linear_and_comes_to_rest_without_chatter():
    p = SimulatedPlant(CFG, RATE, QUIET.with_effects(CoulombFriction(0.2)))
    n = int(RATE * 3)
    u = np.zeros((n, 4))
    u[:10] = 10.0
    forces = np.empty((n, 4))
    heave = np.empty(n)
    for i in range(n):
        p.step(u[i])
        forces[i] = p._w
        heave[i] = p.accel_m_per_s2.mean()
    peaks, _ = scipy.signal.find_peaks(np.abs(heave[20:]))
    amps = np.abs(heave[20:])[peaks][:5]
    ratios = amps[1:] / amps[:-1]
    # Dry friction takes a fixed amount per half cycle, so the relative decay grows as the
    # amplitude falls (viscous damping alone would keep the ratio constant).
    assert (np.diff(ratios) < 0).all()
    assert np.abs(heave[-1000:]).max() < 1e-3 * np.abs(heave).max()  # at rest ...
    assert np.count_nonzero(np.diff(np.sign(forces[-2000:, 0]))) == 0  # ... and no chatter


def test_nonlinear_integration_converges_with_substeps():
    # A fixed stick velocity, so every run integrates the same friction law.
    st = QUIET.with_effects(CubicStiffness(5e10), CoulombFriction(0.1, stick_velocity_m_per_s=2e-5))
    u = np.random.default_rng(4).standard_normal((3000, 4)) * 4
    y = {s: SimulatedPlant(CFG, RATE, st.with_(substeps=s)).run(u)[0] for s in (1, 2, 4, 16)}
    err = [np.std(y[s] - y[16]) / np.std(y[16]) for s in (1, 2, 4)]
    # Converging with the sub-step (second order for the smooth cubic force, about first
    # order where the friction sticks).
    assert err[0] > 1.8 * err[1] > 3.2 * err[2]
    assert err[1] < 0.01


def test_nonlinear_effects_vanish_at_zero_strength():
    u = np.random.default_rng(4).standard_normal((3000, 4))
    y0, _ = SimulatedPlant(CFG, RATE, QUIET).run(u)
    y1, _ = SimulatedPlant(CFG, RATE, QUIET.with_effects(CubicStiffness(0.0))).run(u)
    np.testing.assert_allclose(y1, y0, atol=1e-12)


def test_all_effects_at_once():
    effects = (ComOffset(0.01, 0.005), PlateFlex(280.0, 0.03), SensorGain(2, 1.04), ActuatorGain(3, 0.96),
               ActuatorLag(200.0), TimeDelay(0.0007), SensorHighpass(0.5), CubicStiffness(1e10),
               CoulombFriction(0.05))
    st = SimSettings(effects=effects)
    p = SimulatedPlant(CFG, RATE, st, seed=3)
    y, b = p.run(np.random.default_rng(0).standard_normal((4000, 4)))
    assert np.isfinite(y).all() and np.isfinite(b).all()
    # The linear effects compose: gains, delay and lag multiply.
    lin = QUIET.with_effects(SensorGain(2, 1.04), ActuatorGain(3, 0.96), TimeDelay(0.0007), ActuatorLag(200.0))
    r = SimulatedPlant(CFG, RATE, lin).frf(F[:5])[:, :4] / H0[:5]
    expected = (1.04 * 0.96) * np.exp(-2j * np.pi * F[:5] * 0.0007) / (1 + 1j * F[:5] / 200.0)
    np.testing.assert_allclose(r[:, 1, 2], expected, rtol=3e-3)
    assert {e["effect"] for e in p.truth()["effects"]} == {e.name for e in effects}


def test_duplicate_effects_are_refused():
    with pytest.raises(ValueError, match="twice"):
        SimSettings(effects=(TimeDelay(0.001), TimeDelay(0.002)))
    SimSettings(effects=(SensorGain(1, 1.1), SensorGain(2, 0.9)))  # one per channel is fine


LINEAR_EFFECTS = {
    "com_offset": (ComOffset(0.02, -0.01),),
    "plate_flex": (PlateFlex(120.0, 0.05),),
    "sensor_gain": (SensorGain(2, 1.1),),
    "actuator_gain": (ActuatorGain(4, 0.8),),
    "actuator_lag": (ActuatorLag(50.0),),
    "time_delay": (TimeDelay(0.00071),),
    "sensor_highpass": (SensorHighpass(3.0),),
    "all": (ComOffset(0.02, -0.01), PlateFlex(120.0, 0.05), SensorGain(2, 1.1), ActuatorGain(4, 0.8),
            ActuatorLag(50.0), TimeDelay(0.00071), SensorHighpass(3.0)),
}


@pytest.mark.parametrize("name", list(LINEAR_EFFECTS))
def test_stepping_matches_the_exact_sampled_frf_for_every_linear_effect(name):
    """What step() does and what frf() says agree for every linear effect and all together
    (a stepped-sine test on actuator 2 at a resonance and at the twist mode)."""
    p = SimulatedPlant(CFG, RATE, QUIET.with_effects(*LINEAR_EFFECTS[name]))
    n = int(RATE * 6)
    t = np.arange(n) / RATE
    keep = t >= 4.0
    for f0 in (9.0, 120.0):
        p.reset()
        u = np.zeros((n, 4))
        u[:, 1] = np.sin(2 * np.pi * f0 * t) + 0.3 * np.sin(2 * np.pi * 2 * f0 * t)
        y, _ = p.run(u)
        e = np.exp(-2j * np.pi * f0 * t[keep])
        measured = (y[keep] * e[:, None]).mean(axis=0) / (u[keep, 1] * e).mean()
        exact = p.frf([f0])[0, :4, 1]
        np.testing.assert_allclose(measured, exact, rtol=2e-3, atol=2e-3 * np.abs(exact).max())


@pytest.mark.parametrize("null_effect", [CubicStiffness(0.0), CoulombFriction(0.0)])
def test_nonlinear_path_reproduces_the_linear_one_with_every_linear_effect(null_effect):
    """With the nonlinear force switched to zero strength the sub-stepped path (segments of a
    split delay, floor interpolated inside sub-steps, twist coordinate) must give the linear
    plant's readings: it is the same exact discretisation, composed differently."""
    linear = SimSettings(floor=FloorSettings(kind="random", level_m_per_s2_rms=0.05), noise_m_per_s2_rms=0.0,
                         quantize=False, effects=LINEAR_EFFECTS["all"], substeps=3)
    u = np.random.default_rng(2).standard_normal((3000, 4))
    y0, b0 = SimulatedPlant(CFG, RATE, linear, seed=5).run(u)
    y1, b1 = SimulatedPlant(CFG, RATE, linear.with_effects(null_effect), seed=5).run(u)
    np.testing.assert_allclose(y1, y0, rtol=0, atol=1e-9 * np.abs(y0).max())
    np.testing.assert_allclose(b1, b0, rtol=0, atol=1e-9 * np.abs(b0).max())


@pytest.mark.parametrize("adc", ["integrating", "point"])
@pytest.mark.parametrize("effect, tol", [(CubicStiffness(5e10), 1e-3),
                                         (CoulombFriction(0.1, stick_velocity_m_per_s=2e-5), 5e-3)])
def test_nonlinear_step_against_an_independent_ode_solver(effect, tol, adc):
    """The sub-stepped exponential integrator (default 2 sub-steps) against scipy's LSODA on
    the same continuous model x' = A x + B [u, 0, g(x)], force held per sample, readings the
    mean acceleration over each interval (integrating ADC) or the acceleration at the end of
    it with the held force and the nonlinear forces of that instant (point ADC); tight
    tolerances: the reference is exact to ~1e-9. The error is measured on the *effect*
    (nonlinear minus linear response), what a diagnosis has to estimate."""
    import dataclasses

    import scipy.integrate
    from avis.drivers.sim.model import IN_F, IN_G

    quiet = dataclasses.replace(QUIET, adc=adc)
    p = SimulatedPlant(CFG, RATE, quiet.with_effects(effect))
    u = np.random.default_rng(1).standard_normal((400, 4)) * 4
    y, _ = p.run(u)
    mdl = p.model
    T = 1 / RATE

    def g(x):
        s = mdl.C_nl @ x
        out = np.zeros(8)
        if effect.name == "cubic_stiffness":
            out[:4] = -effect.k3_N_per_m3 * s[:4] ** 3
        else:
            v = s[4:]
            out[4:] = -effect.force_N * v / np.sqrt(v * v + effect.stick_velocity_m_per_s**2)
        return out

    x = np.zeros(mdl.n_states)
    ref = np.zeros_like(y)
    for k in range(len(u) - 1):
        w = np.zeros(16)
        w[IN_F] = u[k]

        def rhs(t, x, w=w):
            w[IN_G] = g(x)
            return mdl.A @ x + mdl.B @ w

        xn = scipy.integrate.solve_ivp(rhs, (0, T), x, method="LSODA", rtol=1e-10, atol=1e-14).y[:, -1]
        if adc == "point":
            w[IN_G] = g(xn)
            ref[k + 1] = mdl.C_y @ xn + mdl.D_y @ w
        else:
            ref[k + 1] = (mdl.S_y @ xn - mdl.S_y @ x) / T
        x = xn
    y_lin, _ = SimulatedPlant(CFG, RATE, quiet).run(u)
    assert np.std(y - ref) / np.std(ref - y_lin) < tol
