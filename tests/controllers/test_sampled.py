"""Sampled-data analysis: checked against python-control and a time-domain simulation."""
from __future__ import annotations

import functools

import control
import numpy as np
import pytest
from scipy import linalg

from avis.config import load_payload
from avis.controllers import analyze_loop, design_controllers
from avis.controllers.sampled import siso_margins
from avis.plant import state_space, transmissibility

RATE = 2000.0


@functools.lru_cache(maxsize=1)
def _designs():
    """The untuned designs of the default table (the seed structure, the untuned LQG weights):
    these tests are about the analysis, and their tolerances are for those loop gains; the tuned
    designs in the payload files are checked in test_objectives, test_tuning and the HIL tests."""
    from avis.controllers.design import design_all
    from avis.controllers.spec import ControllerSpecs, check_specs

    return design_all(load_payload(None).table, check_specs(ControllerSpecs(), RATE), RATE)


def test_zero_controller_gives_the_passive_table():
    p = load_payload(None).table
    z = np.zeros((0, 0))
    a = analyze_loop(p, RATE, z, np.zeros((0, 4)), np.zeros((4, 0)), np.zeros((4, 4)))
    np.testing.assert_allclose(a.transmissibility, transmissibility(p, a.freqs_hz), rtol=1e-12)
    assert a.stable  # the damped table's poles, inside the unit circle
    assert all(np.isinf(m.gain_margin_db) for m in a.loop_at_a_time)


@pytest.mark.filterwarnings("ignore:stability_margins")
@pytest.mark.parametrize("k, poles", [(0.5, [0.9]), (0.02, [0.95, 0.5])])
def test_siso_margins_agree_with_python_control(k, poles):
    """A low-order discrete loop where control.stability_margins is well conditioned."""
    dt = 1.0 / RATE
    den = np.poly(poles)
    # Integrator-like loop with a one-sample delay: L(z) = k / ((z - 1) z) * prod(1 - p) / (z - p).
    L = control.tf([k * np.prod(1 - np.array(poles))], np.polymul([1.0, -1.0, 0.0], den), dt)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(L)
    f = np.logspace(-1, np.log10(0.499 * RATE), 3000)
    m = siso_margins(lambda x: np.array([complex(L(np.exp(2j * np.pi * xi * dt))) for xi in np.atleast_1d(x)]), f)
    assert m.gain_margin_db == pytest.approx(20 * np.log10(gm), abs=1e-4)
    assert m.phase_margin_deg == pytest.approx(pm, abs=1e-4)
    assert m.gain_crossover_hz == pytest.approx(wgc / (2 * np.pi), rel=1e-6)
    assert m.phase_crossover_hz == pytest.approx(wpc / (2 * np.pi), rel=1e-6)


def _simulate_heave(p, ctrl, f_hz: float, settle_s: float = 2.0, n_sub: int = 12) -> complex:
    """Run the real loop in time: continuous table (exact), floor d = sin(2 pi f t) under all
    four springs, accelerations sampled at each tick, ctrl.step, force held one tick later.

    Returns the complex amplitude of the heave z_c's component at f (least-squares fit over
    whole periods after ``settle_s``), i.e. the transmissibility the analysis predicts.
    """
    ss = state_space(p)
    C, Dfull = ss.output("actuator_accel")
    w = 2 * np.pi * f_hz
    T = 1.0 / RATE
    # Floor as an exact oscillator state o = [sin wt, cos wt]: d = o0, d' = w o1.
    Ao = np.array([[0.0, w], [-w, 0.0]])
    ones = np.ones((4, 1))
    A = np.zeros((8, 8))
    A[:6, :6] = ss.A
    A[:6, 6:] = ss.B_d @ ones @ np.array([[1.0, 0.0]]) + ss.B_dd @ ones @ np.array([[0.0, w]])
    A[6:, 6:] = Ao
    Bu = np.vstack([ss.B_u, np.zeros((2, 4))])

    def zoh(tau: float) -> tuple[np.ndarray, np.ndarray]:
        big = np.zeros((12, 12))
        big[:8, :8], big[:8, 8:] = A * tau, Bu * tau
        E = linalg.expm(big)
        return E[:8, :8], E[:8, 8:]

    Phi, Gam = zoh(T)
    Cy = np.hstack([C, Dfull[:, 4:8] @ ones @ np.array([[1.0, 0.0]]) + Dfull[:, 8:12] @ ones @ np.array([[0.0, w]])])
    Dy = Dfull[:, :4]
    periods = max(4, int(np.ceil(0.5 * f_hz)))
    n = int(np.ceil((settle_s + periods / f_hz) * RATE))
    X = np.zeros((n, 8))
    Wh = np.zeros((n, 4))
    x = np.zeros(8)
    x[7] = 1.0  # o(0) = [sin 0, cos 0]
    held = np.zeros(4)
    ctrl.reset()
    for k in range(n):
        X[k], Wh[k] = x, held
        v = ctrl.step(Cy @ x + Dy @ held).copy()
        x = Phi @ x + Gam @ held
        held = v
    k0 = int(np.ceil(settle_s * RATE))
    k1 = k0 + int(round(periods / f_hz * RATE))
    ts, zs = [], []
    for j in range(n_sub):
        Pj, Gj = zoh(j * T / n_sub)
        Xj = X[k0:k1] @ Pj.T + Wh[k0:k1] @ Gj.T
        ts.append((np.arange(k0, k1) + j / n_sub) * T)
        zs.append(Xj[:, 0])
    t, z = np.concatenate(ts), np.concatenate(zs)
    coef, *_ = np.linalg.lstsq(np.column_stack([np.sin(w * t), np.cos(w * t)]), z, rcond=None)
    return complex(coef[0], coef[1])  # z = Re(T) sin + Im(T) cos for d = sin


@pytest.mark.parametrize("name, f_hz", [("loop_shaping", 9.0), ("loop_shaping", 30.0), ("lqg", 7.0),
                                        ("pole_placement", 100.0)])
def test_transmissibility_matches_time_domain_loop(name, f_hz):
    """The fundamental-harmonic formula equals what the sampled loop does in time."""
    ds = _designs()
    p = load_payload(None).table
    a = ds[name].analysis
    sim = _simulate_heave(p, ds.make(name), f_hz)
    ana = analyze_loop(p, RATE, ds[name].A, ds[name].B, ds[name].C, ds[name].D, freqs_hz=np.array([f_hz, 2 * f_hz]))
    assert abs(20 * np.log10(abs(sim) / abs(ana.transmissibility[0]))) < 0.01
    assert abs(np.degrees(np.angle(sim / ana.transmissibility[0]))) < 0.2
    # and the design's own grid says the same
    assert abs(a.at_db(f_hz) - 20 * np.log10(abs(sim))) < 0.05


def test_delay_is_in_the_loop():
    """Removing the computation delay from the analysis would raise the phase margin: it is there.

    The loop-shaping crossover phase equals the diagonal plant + controller phase minus the
    1.5-sample lag of hold and delay; check the lag by comparing with a rate 4x higher.
    """
    from avis.controllers.design import design_all
    from avis.controllers.spec import ControllerSpecs, check_specs

    p = load_payload(None).table
    # the same (untuned) structure at both rates: 15 Hz crossover, 500 Hz roll-off
    slow = design_all(p, check_specs(ControllerSpecs(), RATE), RATE)["loop_shaping"].analysis.diagonal[0]
    fast = design_all(p, check_specs(ControllerSpecs(), 4 * RATE), 4 * RATE)["loop_shaping"].analysis.diagonal[0]
    lag_slow = 360 * fast.gain_crossover_hz * 1.5 / RATE
    lag_fast = 360 * fast.gain_crossover_hz * 1.5 / (4 * RATE)
    assert fast.phase_margin_deg - slow.phase_margin_deg == pytest.approx(lag_slow - lag_fast, abs=1.5)


def test_analyze_controller_for_a_payload_swap():
    """A controller designed for the bare table, checked on the heavy payload's plant."""
    from avis.config import list_payloads
    from avis.controllers import PassiveController, analyze_controller

    heavy = load_payload(next(p for p in list_payloads() if p.stem == "heavy_instrument")).table
    a = analyze_controller(heavy, _designs().make("loop_shaping"))
    assert a.stable and min(m.gain_margin_db for m in a.loop_at_a_time) > 6.0
    passive = analyze_controller(heavy, PassiveController(RATE))
    np.testing.assert_allclose(passive.transmissibility, transmissibility(heavy, passive.freqs_hz), rtol=1e-12)


def _perturbed(p, case: str):
    k = np.array(p.spring_stiffness_N_per_m)
    return {
        "springs -30%": p.with_(spring_stiffness_N_per_m=tuple(k * 0.7)),
        "springs +30%": p.with_(spring_stiffness_N_per_m=tuple(k * 1.3)),
        "mass +50%": p.with_(mass_kg=p.mass_kg * 1.5, inertia_xx_kgm2=p.inertia_xx_kgm2 * 1.5,
                             inertia_yy_kgm2=p.inertia_yy_kgm2 * 1.5),
        "mass -20%": p.with_(mass_kg=p.mass_kg * 0.8, inertia_xx_kgm2=p.inertia_xx_kgm2 * 0.8,
                             inertia_yy_kgm2=p.inertia_yy_kgm2 * 0.8),
        "actuator damping / 2": p.with_(actuator_damping_Ns_per_m=p.actuator_damping_Ns_per_m / 2),
        "centre of mass off": p.with_(com_x_m=0.03, com_y_m=-0.02),
    }[case]


@pytest.mark.parametrize("case", ["mass +50%"] + [pytest.param(c, marks=pytest.mark.slow) for c in (
    "springs -30%", "springs +30%", "mass -20%", "actuator damping / 2", "centre of mass off")])
@pytest.mark.parametrize("name", ["loop_shaping", "lqg"])
def test_designs_tolerate_model_error(name, case):
    """Designed for the nominal table, run on a wrong one: still stable, margins, isolation."""
    from avis.controllers import analyze_controller

    p = _perturbed(load_payload(None).table, case)
    a = analyze_controller(p, _designs().make(name))
    assert a.stable
    assert min(m.gain_margin_db for m in a.loop_at_a_time) >= 6.0
    assert min(m.phase_margin_deg for m in a.loop_at_a_time) >= 35.0
    assert a.peak_db <= 6.0 < float(20 * np.log10(np.abs(a.passive).max()))


@pytest.mark.parametrize("twist_filter, stable", [(True, True), (False, False)])
def test_plate_twist_mode_cannot_destabilize_loop_shaping(twist_filter, stable):
    """A lightly damped plate twist mode (the simulated plant's plate_flex effect, 400 Hz) sits
    where hold, delay and roll-off have turned the collocated loops' phase: fed back directly it
    goes unstable; with the rigid-body fit of the readings (twist removed) it is invisible."""
    import dataclasses

    from avis.controllers.design import design_all
    from avis.controllers.sampled import closed_loop_matrix, zoh_plant
    from avis.controllers.spec import specs_from_config
    from avis.drivers.sim.model import IN_F, build_model
    from avis.drivers.sim.settings import SimSettings, parse_effect

    cfg = load_payload(None)
    specs = specs_from_config(cfg, RATE)
    specs = specs.replace(loop_shaping=dataclasses.replace(specs.loop_shaping, twist_filter=twist_filter))
    d = design_all(cfg.table, specs, RATE)["loop_shaping"]
    assert d.ok  # the rigid design model cannot tell the two apart
    flex = SimSettings.from_config(cfg).with_effects(parse_effect("plate_flex:frequency_hz=400,damping_ratio=0.005"))
    m = build_model(cfg, flex)
    plant = zoh_plant(control.ss(m.A, m.B[:, IN_F], m.C_y, m.D_y[:, IN_F]), RATE)
    rho = np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(plant, d.A, d.B, d.C, d.D))))
    assert (rho < 1.0) == stable


@pytest.mark.parametrize("name, f_hz", [("loop_shaping", 9.0), ("lqg", 7.0)])
def test_analysis_agrees_with_the_simulated_plant_in_closed_loop(name, f_hz):
    """The step object in closed loop with avis.drivers.sim's plant (its own timing: boxcar ADC,
    force held from the tick it is computed) shows the transmissibility the analysis predicts.

    The analysis assumes half a sample more lag (point sample + one full sample of delay), so
    it is the conservative one; at these frequencies that is worth a few tenths of a dB.
    """
    import dataclasses

    from avis.drivers.sim.plant import SimulatedPlant
    from avis.drivers.sim.settings import FloorSettings, SimSettings
    from avis.plant import build_matrices

    cfg = load_payload(None)
    s = SimSettings.from_config(cfg)
    s = dataclasses.replace(s, floor=FloorSettings(kind="sine", frequency_hz=f_hz, level_m_per_s2_rms=0.01),
                            quantize=False, noise_m_per_s2_rms=0.0)
    plant = SimulatedPlant(cfg, RATE, s, seed=1)
    ctrl = _designs().make(name)
    n = int(5 * RATE)
    Y, B = np.zeros((n, 4)), np.zeros((n, 4))
    y = plant.accel_m_per_s2.copy()
    for k in range(n):
        y, b = plant.step(ctrl.step(y).copy())
        Y[k], B[k] = y, b
        y = y.copy()
    t = np.arange(n) / RATE
    keep = t > 2.5
    X = np.column_stack([np.sin(2 * np.pi * f_hz * t[keep]), np.cos(2 * np.pi * f_hz * t[keep])])
    heave = Y[keep] @ np.linalg.pinv(build_matrices(cfg.table).T_actuator)[0]
    cz, *_ = np.linalg.lstsq(X, heave, rcond=None)
    cb, *_ = np.linalg.lstsq(X, B[keep].mean(axis=1), rcond=None)
    sim = complex(*cz) / complex(*cb)
    d = _designs()[name]
    ana = analyze_loop(cfg.table, RATE, d.A, d.B, d.C, d.D, freqs_hz=np.array([f_hz, 2 * f_hz])).transmissibility[0]
    assert abs(20 * np.log10(abs(sim) / abs(ana))) < 0.5
    assert abs(np.degrees(np.angle(sim / ana))) < 3.0


@pytest.mark.parametrize("name", ["loop_shaping", "lqg"])
def test_sensor_noise_force_matches_monte_carlo(name):
    """The Lyapunov figure equals the rms force of the loop driven by random sensor noise."""
    from avis.controllers.sampled import discrete_plant

    d = _designs()[name]
    sigma = d.analysis.sensor_noise_m_per_s2_rms
    P = discrete_plant(load_payload(None).table, RATE)
    ctrl = d.make()
    rng = np.random.default_rng(7)
    x, w = np.zeros(6), np.zeros(4)
    n = 40000
    V = np.zeros((n, 4))
    for k in range(n):
        y = P.C @ x + P.D @ w + sigma * rng.standard_normal(4)
        v = ctrl.step(y).copy()
        x = P.Ad @ x + P.Bd @ w
        w = v
        V[k] = v
    rms = V[n // 4:].std(axis=0)
    # The loop-shaping leak (0.2 Hz) correlates the force over seconds: compare the channels'
    # mean power (the four channels are the same by symmetry), a steadier estimate.
    assert np.sqrt(np.mean(rms**2)) == pytest.approx(np.sqrt(np.mean(d.analysis.noise_force_N_rms**2)), rel=0.08)
