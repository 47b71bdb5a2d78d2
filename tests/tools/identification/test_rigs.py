"""Tests of avis.tools.identification.rigs: single-mount rig and actuator rig (eq. 31) fitted by the updater."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from avis.tools.identification.frf import estimate_frf
from avis.tools.identification.rigs import (
    ActuatorRig,
    SingleMountRig,
    actuator_frf,
    fit_actuator,
    fit_single_mount,
    single_mount_frf,
)

SEED_ACTUATOR = ActuatorRig(moving_mass_kg=0.34275, stiffness_N_per_m=10200.0, damping_Ns_per_m=20.7,
                            force_constant_N_per_A=14.7, resistance_ohm=6.34)


def _noisy(H: np.ndarray, rel: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    sigma = rel * np.abs(H)
    return H + sigma / np.sqrt(2) * (rng.standard_normal(H.size) + 1j * rng.standard_normal(H.size)), sigma


def test_single_mount_frf_physics():
    p = SingleMountRig(mass_kg=5.0, spring_stiffness_N_per_m=7000.0, actuator_stiffness_N_per_m=9000.0,
                       actuator_damping_Ns_per_m=20.0)
    f = np.array([0.01, p.natural_frequency_hz, 1000.0])
    disp = single_mount_frf(p, f, "force", "disp")
    assert disp[0] == pytest.approx(1 / 16000.0, rel=1e-4)  # static compliance 1 / (k + ka)
    assert np.angle(disp[1], deg=True) == pytest.approx(-90.0, abs=1e-6)  # phase quadrature at resonance
    accel = single_mount_frf(p, f, "force", "accel")
    assert abs(accel[2]) == pytest.approx(1 / 5.0, rel=1e-3)  # mass line 1 / m
    T = single_mount_frf(p, f, "base_accel", "accel")
    assert abs(T[0]) == pytest.approx(1.0, rel=1e-5)  # moves with the floor at DC
    assert abs(T[2]) < 0.01  # isolates above resonance
    with pytest.raises(ValueError, match="input must be"):
        single_mount_frf(p, f, "voltage", "accel")


@pytest.mark.parametrize("inp,out,names", [("force", "accel", ("m", "k", "Da")), ("force", "disp", ("m", "ka", "Da")),
                                           ("base_accel", "accel", ("k", "Da")), ("base_accel", "disp", ("ka", "Da"))])
def test_single_mount_fit_recovers_the_truth(inp, out, names):
    truth = SingleMountRig(mass_kg=4.8, spring_stiffness_N_per_m=7282.0, actuator_stiffness_N_per_m=10200.0,
                           actuator_damping_Ns_per_m=20.7)
    start = SingleMountRig(mass_kg=4.8 if "m" not in names else 4.0, spring_stiffness_N_per_m=6958.0,
                           actuator_stiffness_N_per_m=10200.0 if "ka" not in names else 8902.0,
                           actuator_damping_Ns_per_m=15.0)
    if "ka" in names:
        start = SingleMountRig(start.mass_kg, 7282.0, 8902.0, 15.0)
    f = np.linspace(2.0, 80.0, 400)
    H, sigma = _noisy(single_mount_frf(truth, f, inp, out), 0.01, seed=len(names))
    res = fit_single_mount(f, H, start, names, inp, out, weights=1 / sigma)
    for n in names:
        true = {"m": 4.8, "k": 7282.0, "ka": 10200.0, "Da": 20.7}[n]
        assert res.values[n] == pytest.approx(true, rel=0.02), n
        assert abs(res.values[n] - true) < 4 * res.std[n], n
    assert res.fit.chi2_after == pytest.approx(1.0, abs=0.3)


def test_single_mount_from_time_series_with_the_h1_estimator():
    """End to end: a simulated single-mount rig driven by random force, H1, fit."""
    truth = SingleMountRig(mass_kg=4.8, spring_stiffness_N_per_m=7282.0, actuator_stiffness_N_per_m=0.0,
                           actuator_damping_Ns_per_m=12.0)
    fs = 1000.0
    sysc = scipy.signal.lti([1.0, 0.0, 0.0], [truth.mass_kg, truth.actuator_damping_Ns_per_m, truth.spring_stiffness_N_per_m])
    sysd = sysc.to_discrete(1 / fs, method="bilinear")
    rng = np.random.default_rng(2)
    u = rng.standard_normal(120000)
    y = scipy.signal.dlsim(sysd, u)[1][:, 0] + 1e-3 * rng.standard_normal(u.size)
    est = estimate_frf(u, y, fs, band_hz=(3.0, 40.0), output_kind="actuator_accel")
    # Bilinear discretisation warps frequency slightly: fit below 40 Hz where it is < 0.2 %.
    res = fit_single_mount(est.freqs_hz, est.H[:, 0, 0], SingleMountRig(4.0, 6000.0, 0.0, 20.0), ("m", "k", "Da"),
                           weights=1 / np.maximum(est.H_std[:, 0, 0], 1e-12))
    assert res.values["m"] == pytest.approx(4.8, rel=0.01)
    assert res.values["k"] == pytest.approx(7282.0, rel=0.01)
    assert res.values["Da"] == pytest.approx(12.0, rel=0.05)


def test_single_mount_refuses_unidentifiable_choices():
    f = np.linspace(2, 50, 50)
    H = single_mount_frf(SingleMountRig(), f)
    with pytest.raises(ValueError, match="only k \\+ ka"):
        fit_single_mount(f, H, SingleMountRig(), ("k", "ka"))
    with pytest.raises(ValueError, match="fix m"):
        fit_single_mount(f, H, SingleMountRig(), ("m", "k"), input="base_accel")
    with pytest.raises(ValueError, match="unknown rig parameter"):
        fit_single_mount(f, H, SingleMountRig(), ("mass",))


def test_actuator_frf_matches_eq_31_limits():
    p = SEED_ACTUATOR
    f = np.array([0.01, 1e4])
    H = actuator_frf(p, f)
    # High frequency (L = 0): F/U -> -C2 / R; low frequency: -m C2 s^2 / (k R).
    assert H[1] == pytest.approx(-p.force_constant_N_per_A / p.resistance_ohm, rel=1e-3)
    s = 2j * np.pi * 0.01
    assert H[0] == pytest.approx(-p.moving_mass_kg * p.force_constant_N_per_A * s**2 / (p.stiffness_N_per_m * p.resistance_ohm),
                                 rel=1e-3)
    # With inductance the response rolls off above the coil pole.
    q = ActuatorRig(inductance_H=6.34 / (2 * np.pi * 300.0))
    assert q.coil_pole_hz == pytest.approx(300.0)
    hi = actuator_frf(q, np.array([3000.0]))
    assert abs(hi[0]) < 0.15 * q.force_constant_N_per_A / q.resistance_ohm


def test_actuator_fit_seed_case_without_coil_pole():
    """The seed's procedure: m_a and R measured, C1 = 0, L neglected; fit k_a, d_a, C2."""
    f = np.geomspace(5.0, 500.0, 300)
    H, sigma = _noisy(actuator_frf(SEED_ACTUATOR, f), 0.01, seed=3)
    start = ActuatorRig(stiffness_N_per_m=8000.0, damping_Ns_per_m=15.0, force_constant_N_per_A=10.0)
    res = fit_actuator(f, H, start, weights=1 / sigma)
    assert not res.coil_pole_detected
    assert res.names == ("ka", "da", "C2")
    for n, true in {"ka": 10200.0, "da": 20.7, "C2": 14.7}.items():
        assert res.values[n] == pytest.approx(true, rel=0.02)
        assert abs(res.values[n] - true) < 4 * res.std[n]


def test_actuator_fit_detects_the_coil_pole():
    truth = SEED_ACTUATOR.__class__(**{**SEED_ACTUATOR.__dict__, "inductance_H": 6.34 / (2 * np.pi * 250.0)})
    f = np.geomspace(5.0, 1000.0, 300)
    H, sigma = _noisy(actuator_frf(truth, f), 0.01, seed=4)
    res = fit_actuator(f, H, ActuatorRig(stiffness_N_per_m=8000.0, damping_Ns_per_m=15.0, force_constant_N_per_A=10.0),
                       weights=1 / sigma)
    assert res.coil_pole_detected and res.p_value < 1e-3
    assert res.params.coil_pole_hz == pytest.approx(250.0, rel=0.03)
    assert res.values["ka"] == pytest.approx(10200.0, rel=0.02)
    assert res.values["C2"] == pytest.approx(14.7, rel=0.02)


def test_actuator_fit_refuses_what_eq_31_cannot_separate():
    f = np.geomspace(5.0, 500.0, 50)
    H = actuator_frf(SEED_ACTUATOR, f)
    with pytest.raises(ValueError, match="ka/ma and da/ma"):
        fit_actuator(f, H, SEED_ACTUATOR, names=("ma", "ka", "da", "C2"))
    with pytest.raises(ValueError, match="C2/R"):
        fit_actuator(f, H, SEED_ACTUATOR, names=("C2", "R"))
    with pytest.raises(ValueError, match="non-physical"):
        ActuatorRig(resistance_ohm=0.0)
