"""Transmissibility, sensor maps and the working-point law."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from avis.plant import (
    SEED_UPDATED, STANDARD_GRAVITY_M_PER_S2, TWIST_PATTERN, SpringLaw, TableParameters, actuator_points_m,
    build_matrices, db, rigid_fit, static_state, transmissibility, twist_residual_vector,
)


def test_passive_transmissibility_tends_to_one_at_low_frequency():
    T = transmissibility(SEED_UPDATED, np.array([0.01, 0.1, 0.5]))
    np.testing.assert_allclose(np.abs(T), 1.0, atol=4e-3)
    assert abs(np.angle(T[0])) < 1e-3


def test_passive_transmissibility_peak_at_heave_resonance():
    f = np.linspace(5, 15, 4001)
    T = db(transmissibility(SEED_UPDATED, f))
    assert f[np.argmax(T)] == pytest.approx(9.12, abs=0.05)
    assert T.max() == pytest.approx(22.8, abs=0.5)  # the passive resonance peak is about +23 dB


def _slope_db_per_decade(p, f1, f2):
    T = db(transmissibility(p, np.array([f1, f2])))
    return (T[1] - T[0]) / np.log10(f2 / f1)


def test_passive_transmissibility_falls_40_db_per_decade_above_resonance():
    # Between the resonances (~9-12 Hz) and the damper corner 4(k+ka)/(2 pi 4 Da) ~ 126 Hz the
    # mount is a spring: -40 dB/decade.
    assert _slope_db_per_decade(SEED_UPDATED, 25.0, 45.0) == pytest.approx(-40, abs=3)
    undamped = SEED_UPDATED.with_(actuator_damping_Ns_per_m=0.0)
    assert _slope_db_per_decade(undamped, 200.0, 2000.0) == pytest.approx(-40, abs=0.5)


def test_viscous_mount_damping_limits_the_high_frequency_slope_to_20_db():
    # Physics the "40 dB/decade" glosses over: a damper in parallel with the spring
    # (eq. 14) transmits Da s d, so far above k/Da the slope is -20 dB/decade.
    assert _slope_db_per_decade(SEED_UPDATED, 2000.0, 20000.0) == pytest.approx(-20, abs=1)


@given(st.floats(-1e-3, 1e-3), st.floats(-1e-2, 1e-2), st.floats(-1e-2, 1e-2))
def test_rigid_fit_recovers_generalised_coordinates_and_no_twist(z, px, py):
    pts = actuator_points_m(0.348, 0.300, 0.055)
    q = np.array([z, px, py])
    y = build_matrices(SEED_UPDATED).T_actuator @ q
    q_hat, twist = rigid_fit(y, pts)
    np.testing.assert_allclose(q_hat, q, atol=1e-14)
    assert abs(twist) < 1e-14


def test_twist_is_the_plus_minus_pattern():
    w = twist_residual_vector(actuator_points_m(0.348, 0.300, 0.055))
    np.testing.assert_allclose(w, TWIST_PATTERN / 2, atol=1e-12)
    _, twist = rigid_fit(0.1 * TWIST_PATTERN, actuator_points_m(0.348, 0.300, 0.055))
    assert twist == pytest.approx(0.2)


def test_static_loads_balance_weight_and_moments():
    p = TableParameters(com_x_m=0.03, com_y_m=-0.02, spring_stiffness_N_per_m=(7000, 6500, 7200, 6900))
    s = static_state(p)
    W = p.mass_kg * STANDARD_GRAVITY_M_PER_S2
    pts = np.array([[0.174, -0.15], [-0.174, -0.15], [-0.174, 0.15], [0.174, 0.15]])
    assert s.load_N.sum() == pytest.approx(W)
    assert (s.load_N * pts[:, 0]).sum() == pytest.approx(W * 0.03)
    assert (s.load_N * pts[:, 1]).sum() == pytest.approx(W * -0.02)
    # rigid plate: the deflections satisfy constraint (4)
    d = s.deflection_m
    assert d[0] + d[2] == pytest.approx(d[1] + d[3])


def test_logarithmic_law_stiffens_with_load_and_constant_law_does_not():
    law = SpringLaw("logarithmic", 6958.0, reference_load_N=47.2533, slope_N_per_m=2500.0)
    bare = static_state(SEED_UPDATED, law)
    heavy = static_state(SEED_UPDATED.with_(mass_kg=31.274), law)
    np.testing.assert_allclose(bare.stiffness_N_per_m, 6958.0, rtol=1e-4)
    assert (heavy.stiffness_N_per_m > bare.stiffness_N_per_m + 1000).all()
    const = static_state(SEED_UPDATED.with_(mass_kg=31.274), SpringLaw("constant", 6958.0))
    np.testing.assert_allclose(const.stiffness_N_per_m, 6958.0)
    assert const.deflection_m[0] == pytest.approx(31.274 * STANDARD_GRAVITY_M_PER_S2 / 4 / 6958.0)


def test_off_centre_payload_loads_nearer_springs_more():
    law = SpringLaw("logarithmic", 6958.0, reference_load_N=47.2533, slope_N_per_m=2500.0)
    s = static_state(TableParameters(mass_kg=25.0, com_x_m=0.03, com_y_m=-0.02), law)
    # spring 1 sits at (+x, -y): closest to the centre of mass, most load, stiffest
    assert np.argmax(s.load_N) == 0 and np.argmax(s.stiffness_N_per_m) == 0
    assert np.argmin(s.load_N) == 2


def test_non_physical_parameters_are_refused():
    for bad in ({"mass_kg": -1.0}, {"a_m": 0.0}, {"inertia_xx_kgm2": 0.0}, {"spring_stiffness_N_per_m": (1, 1, 1, -1)},
                {"com_x_m": 0.2}, {"L1_m": float("nan")}):
        with pytest.raises(ValueError, match=list(bad)[0]):
            TableParameters(**bad)
