"""Objectives on the sampled loop: disk margins, the mu bound, the uncertainty set's plants."""
from __future__ import annotations

import dataclasses

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from avis.config import load_payload
from avis.controllers.loop_shaping import design_loop_shaping
from avis.controllers.objectives import (LoopEvaluator, Targets, UncertaintySet, delayed_zoh_plant, disk_margin_siso,
                                         margins_from_alpha, mu_upper_bound)
from avis.controllers.sampled import analyze_loop, closed_loop_matrix, discrete_plant
from avis.controllers.spec import specs_from_config

RATE = 2000.0


@pytest.fixture(scope="module")
def seed_design():
    cfg = load_payload(None)
    ls = dataclasses.replace(specs_from_config(cfg, RATE).loop_shaping, bandwidth_hz=15.0, leak_hz=0.2,
                             lead_zero_hz=None, lead_pole_hz=None, rolloff_hz=500.0, rolloff_damping=0.7)
    return cfg, design_loop_shaping(cfg.table, ls, RATE)


@pytest.fixture(scope="module")
def evaluator():
    return LoopEvaluator(load_payload(None).table, RATE, 20.0, 1.0e-4)


def test_seed_design_disk_margins_match_the_independent_check(seed_design, evaluator):
    """Issue 16 checked the seed's loop shaping (15 Hz, 0.2 Hz leak, 500 Hz roll-off) against a
    plant model written independently: +-21.9 dB / +-81 deg one loop at a time, +-18.1 dB /
    +-76 deg all four at once, peak +0.6 dB at 0.8 Hz."""
    _, d = seed_design
    o = evaluator.evaluate(d.A, d.B, d.C, d.D)
    assert o.disk_gain_margin_loop_db == pytest.approx(21.9, abs=0.1)
    assert o.disk_phase_margin_loop_deg == pytest.approx(81, abs=0.5)
    assert o.disk_gain_margin_all_db == pytest.approx(18.1, abs=0.1)
    assert o.disk_phase_margin_all_deg == pytest.approx(76, abs=0.5)
    assert o.peak_db == pytest.approx(0.58, abs=0.02) and 0.7 < o.peak_hz < 0.9
    assert o.robust_stable


def test_figures_agree_with_analyze_loop(seed_design, evaluator):
    cfg, d = seed_design
    f = np.array([evaluator.resonance_hz, 30.0, 100.0])
    a = analyze_loop(cfg.table, RATE, d.A, d.B, d.C, d.D, freqs_hz=f)
    o = evaluator.evaluate(d.A, d.B, d.C, d.D)
    t = 20 * np.log10(np.abs(a.transmissibility))
    p = 20 * np.log10(np.abs(a.passive))
    assert o.resonance_reduction_db == pytest.approx(p[0] - t[0], abs=1e-9)
    assert o.excess_30hz_db == pytest.approx(t[1] - p[1], abs=1e-9)
    assert o.excess_100hz_db == pytest.approx(t[2] - p[2], abs=1e-9)
    # the per-loop disk margin from analyze_loop's loop-at-a-time transfer on its own grid
    full = analyze_loop(cfg.table, RATE, d.A, d.B, d.C, d.D)
    alpha = min(disk_margin_siso(1 / (1 + full.loop_gain[:, i])) for i in range(4))
    assert margins_from_alpha(alpha)[0] == pytest.approx(o.disk_gain_margin_loop_db, abs=0.05)
    assert o.noise_force_N_rms == pytest.approx(float(np.max(full.noise_force_N_rms)), rel=1e-9)


def test_siso_disk_margin_is_python_control_s():
    """Same formula as control.disk_margins (skew 0) on a discrete loop with delay."""
    T = 1 / RATE
    L = control.tf([0.3, 0.1], [1, -1.6, 0.65], T) * control.tf([1], [1, 0], T)
    w = np.linspace(1e-3, np.pi / T * 0.999, 4000)
    dm, dgm, dpm = control.disk_margins(L, w, skew=0.0)
    Lf = L(np.exp(1j * w * T))
    alpha = disk_margin_siso(1 / (1 + Lf))
    assert alpha == pytest.approx(dm, rel=1e-9)
    gm, pm = margins_from_alpha(alpha)
    assert gm == pytest.approx(dgm, rel=1e-6) and pm == pytest.approx(dpm, rel=1e-6)


def test_mu_bound_is_exact_where_scaling_is_all_that_is_needed():
    """[[0, 100], [0.01, 0]]: sigma_max is 100, mu (= spectral radius here) is 1."""
    M = np.array([[[0, 100], [0.01, 0]]], dtype=complex)
    assert mu_upper_bound(M)[0] == pytest.approx(1.0, rel=1e-5)
    D = np.diag([0.5, 2.0, 1.0]).astype(complex)[None]
    assert mu_upper_bound(D)[0] == pytest.approx(2.0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=32, max_size=32))
def test_mu_bound_lies_between_spectral_radius_and_sigma_max(v):
    """mu of a complex diagonal structure is >= the spectral radius and <= sigma_max."""
    a = np.asarray(v)
    M = (a[:16] + 1j * a[16:]).reshape(1, 4, 4)
    b = mu_upper_bound(M)[0]
    rho = np.max(np.abs(np.linalg.eigvals(M[0])))
    assert rho - 1e-9 <= b <= np.linalg.norm(M[0], 2) + 1e-9


@pytest.mark.parametrize("delay_periods", [0.0, 1.0, 0.3, 1.7, 3.0])
def test_delayed_plant_samples_the_continuous_response_exactly(delay_periods):
    """Against scipy's lsim of the continuous model with the delayed, held input."""
    T = 1 / RATE
    sys = control.ss([[0, 1], [-(2 * np.pi * 40) ** 2, -30]], [[0], [1]], [[-(2 * np.pi * 40) ** 2, -30]], [[1]])
    d = delayed_zoh_plant(sys, RATE, delay_periods * T)
    rng = np.random.default_rng(3)
    u = rng.standard_normal(60)
    sub = 20                                  # the delay falls on the fine grid
    tf = np.arange(60 * sub) * T / sub
    shift = int(round(delay_periods * sub))
    uf = np.concatenate([np.zeros(shift), np.repeat(u, sub)])[:len(tf)]
    _, yf, _ = signal.lsim((sys.A, sys.B, sys.C, sys.D), uf, tf, interp=False)
    x = np.zeros(d.Ad.shape[0])
    y = np.zeros(60)
    for k in range(60):
        y[k] = (d.C @ x + d.D[:, 0] * u[k])[0]
        x = d.Ad @ x + d.Bd[:, 0] * u[k]
    assert np.allclose(y, yf[::sub], rtol=1e-6, atol=1e-6 * np.abs(yf).max())


def test_uncertainty_members_are_the_plants_they_say(seed_design):
    cfg, d = seed_design
    p = cfg.table
    members = dict(UncertaintySet().members(p, RATE))
    assert len(members) == 12
    heavy = p.with_(mass_kg=p.mass_kg * 3, inertia_xx_kgm2=p.inertia_xx_kgm2 * 3, inertia_yy_kgm2=p.inertia_yy_kgm2 * 3)
    r_set = np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(members["mass x3"], d.A, d.B, d.C, d.D))))
    assert r_set == pytest.approx(analyze_loop(heavy, RATE, d.A, d.B, d.C, d.D).spectral_radius, rel=1e-12)
    # +1.5 ms at 2 kHz is three whole samples: z^-3 on the nominal plant's response
    nom = discrete_plant(p, RATE)
    z = np.exp(2j * np.pi * 37.0 / RATE)
    P = lambda m: m.C @ np.linalg.solve(z * np.eye(m.Ad.shape[0]) - m.Ad, m.Bd) + m.D  # noqa: E731
    assert np.allclose(P(members["+1.5 ms delay"]), P(nom) * z**-3, rtol=1e-9)
    g = P(members["sensor 2 gain 0.8"]) / P(nom)
    assert np.allclose(g[1], 0.8) and np.allclose(g[[0, 2, 3]], 1.0)


def test_a_design_fast_enough_for_the_nominal_plant_fails_on_the_light_payload(seed_design, evaluator):
    """Mass x0.3 raises the crossover 3.3x: a 20 Hz loop with a 60/400 Hz lead and 800 Hz roll-off
    (issue 16's hand design, stable with margins on the nominal table) then goes unstable, and
    the evaluator says so; the issue's own check (mass x3 only) missed it."""
    cfg, _ = seed_design
    ls = dataclasses.replace(specs_from_config(cfg, RATE).loop_shaping, bandwidth_hz=20.0, leak_hz=0.02,
                             lead_zero_hz=60.0, lead_pole_hz=400.0, rolloff_hz=800.0, rolloff_damping=0.7)
    d = design_loop_shaping(cfg.table, ls, RATE)
    o = evaluator.evaluate(d.A, d.B, d.C, d.D)
    assert o.stable and o.disk_gain_margin_loop_db > 12.0
    assert o.robust_spectral_radius["mass x0.3"] > 1.0 and not o.robust_stable
    assert o.robust_spectral_radius["mass x3"] < 1.0
    assert not o.checks(Targets())["robust stability"]
