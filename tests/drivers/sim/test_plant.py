"""The linear simulated plant against the seed's physics (avis.plant): FRF, decay, floor,
noise, quantization, saturation, determinism."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal

from avis.config import load_payload
from avis.drivers.sim import FloorSettings, SimSettings, SimulatedPlant, TrueParameters
from avis.drivers.sim.model import build_model, discretize
from avis.plant import G_sys, modes, transmissibility

CFG = load_payload()
QUIET = SimSettings(floor=FloorSettings(kind="none"), noise_m_per_s2_rms=0.0, quantize=False)
RATE = 2000.0


def sine_response(plant: SimulatedPlant, f_hz: float, channel: int, seconds: float = 12.0, settle_s: float = 8.0):
    """Steady-state phasor of the readings per unit force phasor (a stepped-sine test)."""
    n = int(seconds * plant.rate_hz)
    t = np.arange(n) / plant.rate_hz
    u = np.zeros((n, 4))
    u[:, channel] = np.sin(2 * np.pi * f_hz * t)
    y, b = plant.run(u)
    keep = t >= settle_s
    e = np.exp(-2j * np.pi * f_hz * t[keep])
    return (y[keep] * e[:, None]).mean(axis=0) / (u[keep, channel] * e).mean()


def test_discretize_gives_zoh_and_exact_ramp():
    mdl = build_model(CFG, QUIET)
    h = 1 / RATE
    Phi, G0, G1 = discretize(mdl.A, mdl.B, h)
    Ad, Bd, *_ = scipy.signal.cont2discrete((mdl.A, mdl.B, np.eye(mdl.n_states), 0), h, method="zoh")
    np.testing.assert_allclose(Phi, Ad, atol=1e-12)
    np.testing.assert_allclose(G0, Bd, atol=1e-12)
    # Gamma1: the response to a unit ramp input over the step, by fine quadrature.
    taus = np.linspace(0, h, 201)
    vals = np.array([scipy.linalg.expm(mdl.A * (h - s)) @ mdl.B * (s / h) for s in taus])
    np.testing.assert_allclose(G1, scipy.integrate.simpson(vals, x=taus, axis=0), atol=1e-12)


def test_sine_test_matches_exact_sampled_frf():
    p = SimulatedPlant(CFG, RATE, QUIET)
    for f, ch in ((3.0, 0), (9.5, 1), (40.0, 2), (150.0, 3)):
        p.reset()
        measured = sine_response(p, f, ch)
        exact = p.frf([f])[0, :4, ch]
        np.testing.assert_allclose(measured, exact, rtol=2e-4, atol=1e-9)


@pytest.mark.parametrize("f_hz", [1.0, 5.0, 9.1, 12.2, 30.0, 100.0, 400.0])
def test_sampled_frf_is_seed_frf_with_one_sample_delay(f_hz):
    """Readings average the signal over the sample interval: G(jw) e^(-jwT) to O((wT)^2).

    The error is the mass line's aliases, |D| (wT)^2 / (2 pi^2) sum 1/k^2 ~ |D| (wT)^2 / 6, so it
    is bounded relative to the larger of the high-frequency gain D and |G|."""
    p = SimulatedPlant(CFG, RATE, QUIET)
    H = p.frf([f_hz])[0, :4]
    G = G_sys(CFG.table, np.array([f_hz]))[0] * np.exp(-2j * np.pi * f_hz / RATE)
    D = np.abs(G_sys(CFG.table, np.array([1e5]))[0]).max()
    wT = 2 * np.pi * f_hz / RATE
    assert np.abs(H - G).max() <= max(D, np.abs(G).max()) * wT**2 / 4


def test_h1_estimate_from_random_forcing_matches_plant():
    """MIMO H1 with independent white forces on all four actuators (no noise, no floor)."""
    p = SimulatedPlant(CFG, RATE, QUIET)
    u = np.random.default_rng(3).standard_normal((int(RATE * 60), 4))
    y, _ = p.run(u)
    nper = 2048
    f, _ = scipy.signal.csd(u[:, 0], u[:, 0], fs=RATE, nperseg=nper)
    Guu = np.array([[scipy.signal.csd(u[:, j], u[:, i], fs=RATE, nperseg=nper)[1] for j in range(4)] for i in range(4)])
    Gyu = np.array([[scipy.signal.csd(u[:, j], y[:, i], fs=RATE, nperseg=nper)[1] for j in range(4)] for i in range(4)])
    H = np.einsum("ijf,jkf->fik", Gyu, np.linalg.inv(Guu.transpose(2, 0, 1)).transpose(1, 2, 0))
    sel = (f > 20) & (f < 600)  # away from the resonances, where leakage biases H1
    exact = p.frf(f[sel])[:, :4]
    err = np.abs(H[sel] - exact) / np.abs(exact).max(axis=(1, 2), keepdims=True)
    assert np.median(err) < 0.02
    # Symmetry of the seed's transfer matrix (eq. 34): G_12 = G_21 and G_13 = G_31.
    np.testing.assert_allclose(exact[:, 0, 1], exact[:, 1, 0], rtol=1e-9)


@pytest.mark.parametrize("mode_name, pattern", [
    ("heave", [1, 1, 1, 1]), ("pitch_x", [-1, -1, 1, 1]), ("roll_y", [1, -1, -1, 1])])
def test_free_decay_matches_modal_frequency_and_damping(mode_name, pattern):
    """A pulse in a rigid-body force pattern excites one mode (symmetric table); its free decay
    has that mode's damped frequency and damping ratio (avis.plant.modes)."""
    pattern = np.array(pattern, dtype=float)
    p = SimulatedPlant(CFG, RATE, QUIET)
    n = int(RATE * 3)
    u = np.zeros((n, 4))
    u[:4] = 10.0 * pattern
    y, _ = p.run(u)
    heave = y[10:] @ pattern / 4
    t = np.arange(len(heave)) / RATE
    peaks, _ = scipy.signal.find_peaks(heave)
    peaks = peaks[heave[peaks] > 1e-3 * heave.max()]
    tp, ap = t[peaks], heave[peaks]
    f_d = 1.0 / np.mean(np.diff(tp))
    sigma = -np.polyfit(tp, np.log(ap), 1)[0]  # envelope exp(-sigma t)
    mode = next(m for m in modes(CFG.table) if m.name == mode_name)
    assert f_d == pytest.approx(mode.damped_hz, rel=2e-3)
    zeta = sigma / np.hypot(sigma, 2 * np.pi * f_d)
    assert zeta == pytest.approx(mode.damping_ratio, rel=1e-2)
    # One mode only: the readings keep the force pattern's shape.
    resid = y[10:] - np.outer(heave, pattern)
    assert np.abs(resid).max() < 1e-9 * np.abs(y).max()


def test_floor_transmissibility_matches_seed():
    p = SimulatedPlant(CFG, RATE, QUIET)
    f = np.array([2.0, 8.0, 9.13, 20.0, 60.0, 150.0])
    Hf = p.frf(f, "floor")
    # Equal floor motion under the four springs: mean plate reading / mean floor reading.
    T_sim = Hf[:, :4, :].sum(axis=2).mean(axis=1) / Hf[:, 4:, :].sum(axis=2).mean(axis=1)
    np.testing.assert_allclose(T_sim, transmissibility(CFG.table, f), rtol=2e-3)


def test_random_floor_level_pattern_and_measured_transmissibility():
    st = SimSettings(floor=FloorSettings(kind="random", level_m_per_s2_rms=0.02), noise_m_per_s2_rms=0.0,
                     quantize=False)
    p = SimulatedPlant(CFG, RATE, st, seed=5)
    y, b = p.run(np.zeros((int(RATE * 40), 4)))
    assert b[2000:].std(axis=0) == pytest.approx(np.full(4, 0.02), rel=0.08)
    np.testing.assert_allclose(b[:, 0], b[:, 2], rtol=1e-9, atol=1e-15)  # common pattern: one floor
    f, Pbb = scipy.signal.welch(b[:, 0], fs=RATE, nperseg=4096)
    _, Pby = scipy.signal.csd(b[:, 0], y.mean(axis=1), fs=RATE, nperseg=4096)
    sel = (f > 3) & (f < 150)
    T = (Pby / Pbb)[sel]
    err = np.abs(T - transmissibility(CFG.table, f[sel])) / np.abs(transmissibility(CFG.table, f[sel]))
    assert np.median(err) < 0.03
    ind = SimSettings(floor=FloorSettings(kind="random", pattern="independent"), noise_m_per_s2_rms=0.0)
    _, bi = SimulatedPlant(CFG, RATE, ind, seed=5).run(np.zeros((20000, 4)))
    c = np.corrcoef(bi.T)
    assert np.abs(c[np.triu_indices(4, 1)]).max() < 0.1


@pytest.mark.parametrize("kind", ["sine", "sweep"])
def test_deterministic_floors_have_their_level(kind):
    st = SimSettings(floor=FloorSettings(kind=kind, level_m_per_s2_rms=0.05, frequency_hz=7.0, sweep_period_s=4.0),
                     noise_m_per_s2_rms=0.0, quantize=False)
    _, b = SimulatedPlant(CFG, RATE, st).run(np.zeros((int(RATE * 8), 4)))
    assert b.std(axis=0) == pytest.approx(np.full(4, 0.05), rel=0.05)


def test_noise_level_and_quantization_step():
    st = SimSettings(floor=FloorSettings(kind="none"), noise_m_per_s2_rms=3e-3)
    p = SimulatedPlant(CFG, RATE, st, seed=2)
    y, b = p.run(np.zeros((20000, 4)))
    assert y.std(axis=0) == pytest.approx(np.full(4, 3e-3), rel=0.05)
    step = p.adc_step_m_per_s2
    assert step == pytest.approx(2 * 20.0 / 2**24)
    np.testing.assert_allclose(y / step, np.rint(y / step), atol=1e-6)
    coarse = CFG.section("sensors") | {"adc_bits": 8}
    cfg8 = _with_sensors(coarse)
    p8 = SimulatedPlant(cfg8, RATE, SimSettings(floor=FloorSettings(kind="none"), noise_m_per_s2_rms=0.0))
    y8, _ = p8.run(np.random.default_rng(0).standard_normal((2000, 4)) * 5)
    levels = np.unique(np.round(y8 / p8.adc_step_m_per_s2, 9))
    np.testing.assert_allclose(levels, np.rint(levels))
    assert p8.adc_step_m_per_s2 == pytest.approx(40 / 256)


def _with_sensors(values):
    from dataclasses import replace
    vals = dict(CFG.values)
    vals["sensors"] = values
    return replace(CFG, values=vals)


def test_saturation_and_range():
    p1 = SimulatedPlant(CFG, RATE, QUIET)
    p2 = SimulatedPlant(CFG, RATE, QUIET)
    u = np.random.default_rng(1).standard_normal((4000, 4)) * 40
    y1, _ = p1.run(u)
    y2, _ = p2.run(np.clip(u, -20, 20))
    np.testing.assert_array_equal(y1, y2)  # beyond 20 N the amplifier delivers 20 N
    p3 = SimulatedPlant(CFG, RATE, QUIET.with_(saturation_N=500.0))
    y3, _ = p3.run(np.full((400, 4), 400.0))
    assert np.abs(y3).max() == pytest.approx(20.0)  # the ADC clips at full scale ...
    assert not p3.in_range[:4].all() or np.abs(p3.accel_m_per_s2).max() < 20  # ... and says so


def test_determinism_seed_and_reset():
    st = SimSettings()
    u = np.random.default_rng(9).standard_normal((3000, 4))
    a = SimulatedPlant(CFG, RATE, st, seed=11).run(u)
    b = SimulatedPlant(CFG, RATE, st, seed=11).run(u)
    c = SimulatedPlant(CFG, RATE, st, seed=12).run(u)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    p = SimulatedPlant(CFG, RATE, st, seed=11)
    p.run(u)
    p.reset()
    np.testing.assert_array_equal(p.run(u)[0], a[0])


def test_truth_overrides_change_the_plant_like_the_config_would():
    truth = TrueParameters(spring_stiffness_N_per_m=7282.0, actuator_stiffness_N_per_m=10200.0,
                           actuator_damping_Ns_per_m=20.7, mass_kg=20.0)
    p = SimulatedPlant(CFG, RATE, QUIET.with_(truth=truth))
    true_table = CFG.table.with_(spring_stiffness_N_per_m=7282.0, actuator_stiffness_N_per_m=10200.0,
                                 actuator_damping_Ns_per_m=20.7, mass_kg=20.0)
    f = np.array([4.0, 9.0, 11.0, 50.0])
    G = G_sys(true_table, f) * np.exp(-2j * np.pi * f / RATE)[:, None, None]
    np.testing.assert_allclose(p.frf(f)[:, :4], G, rtol=1e-3)
    assert p.truth()["parameters"]["spring_stiffness_N_per_m"] == 7282.0


def test_logarithmic_springs_follow_a_true_mass():
    cfg = load_payload(CFG.path.replace("default.yaml", "heavy_instrument.yaml"))
    p = SimulatedPlant(cfg, RATE, QUIET.with_(truth=TrueParameters(mass_kg=35.0)))
    assert p.model.table.mass_kg == 35.0
    assert min(p.model.table.springs_N_per_m) > max(cfg.table.springs_N_per_m)  # heavier load, stiffer springs


def test_run_rejects_bad_shapes():
    p = SimulatedPlant(CFG, RATE, QUIET)
    with pytest.raises(ValueError, match="shape"):
        p.run(np.zeros((10, 3)))
    with pytest.raises(ValueError, match="rate_hz"):
        SimulatedPlant(CFG, -5.0, QUIET)


def test_free_vibration_energy_balance():
    """After a pulse, the mechanical energy 1/2 q'M q' + 1/2 q K q falls exactly by the work of
    the actuator dampers, the integral of q' D q' (eqs. 20-23): the integrator neither adds
    nor loses energy."""
    from avis.plant import build_matrices
    m = build_matrices(CFG.table)
    p = SimulatedPlant(CFG, RATE, QUIET)
    p.step(np.array([8.0, -3.0, 5.0, 1.0]))
    states = []
    for _ in range(2000):
        p.step(np.zeros(4))
        states.append(p.state[:6])
    x = np.array(states)
    q, qd = x[:, :3], x[:, 3:]
    E = 0.5 * np.einsum("ni,ij,nj->n", qd, m.M, qd) + 0.5 * np.einsum("ni,ij,nj->n", q, m.K, q)
    P = np.einsum("ni,ij,nj->n", qd, m.D, qd)
    dissipated = scipy.integrate.cumulative_trapezoid(P, dx=1 / RATE, initial=0.0)
    np.testing.assert_allclose(E[0] - E, dissipated, atol=2e-4 * E[0])
    assert E[-1] < 0.05 * E[0]


def test_floor_blocks_join_seamlessly():
    from avis.drivers.sim.floor import FloorGenerator
    s = FloorSettings(kind="random", level_m_per_s2_rms=0.02)
    one = FloorGenerator(s, RATE, np.random.default_rng(4)).block(6000)
    gen = FloorGenerator(s, RATE, np.random.default_rng(4))
    parts = np.vstack([gen.block(1000), gen.block(5000)])
    # numpy's Generator draws the same normals in chunks as at once, so the two agree exactly
    # only if the filter state carries over between blocks.
    np.testing.assert_allclose(parts, one, rtol=1e-12, atol=1e-15)
    y = scipy.signal.sosfilt(gen._sos, np.random.default_rng(4).standard_normal((6000, 1)), axis=0)
    np.testing.assert_allclose(one[:, 0], gen._scale * y[:, 0], rtol=1e-12, atol=1e-15)
    sine = FloorGenerator(FloorSettings(kind="sine", frequency_hz=5.0), RATE, np.random.default_rng(0))
    a = np.vstack([sine.block(700), sine.block(1300)])
    t = np.arange(2000) / RATE
    np.testing.assert_allclose(a[:, 0], 0.01 * np.sqrt(2) * np.sin(2 * np.pi * 5.0 * t), atol=1e-12)


@pytest.mark.parametrize("payload", ["offcentre_optics.yaml", "heavy_instrument.yaml"])
def test_other_payloads_match_their_seed_model(payload):
    """Unequal working-point springs and an off-centre CoM (mass matrix of eq. 21 with the CoM
    term) come through to the simulated plant unchanged."""
    cfg = load_payload(CFG.path.replace("default.yaml", payload))
    p = SimulatedPlant(cfg, RATE, QUIET)
    f = np.array([3.0, 7.0, 9.0, 11.0, 14.0, 40.0])
    G = G_sys(cfg.table, f) * np.exp(-2j * np.pi * f / RATE)[:, None, None]
    np.testing.assert_allclose(p.frf(f)[:, :4], G, rtol=2e-3, atol=2e-3 * np.abs(G).max())
