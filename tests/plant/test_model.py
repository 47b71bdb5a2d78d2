"""The plant model against the seed: eqs. (4)-(26), (34), (35), section 4.4, seed-notes."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.plant import (
    SEED_UPDATED, TableParameters, build_matrices, force_response, inertia_xx_from_pitch, inertia_yy_from_roll,
    modes, spring_stiffness_from_heave, state_space,
)

L1, L2, A = 0.348, 0.300, 0.055
k, ka, Da, m, Jxx, Jyy = 6958.0, 8902.0, 20.0, 19.274, 0.313, 0.228


@pytest.fixture(scope="module")
def mats():
    return build_matrices(SEED_UPDATED)


def test_mass_damping_stiffness_equal_eqs_21_to_23(mats):
    np.testing.assert_allclose(mats.M, np.diag([m, Jxx, Jyy]), atol=1e-12)  # (21)
    D = np.diag([4 * Da, Da * L2**2, Da * (L1**2 - 4 * L1 * A + 4 * A**2)])  # (22)
    np.testing.assert_allclose(mats.D, D, atol=1e-9)
    K = np.diag([4 * (k + ka), L2**2 * (k + ka), L1**2 * k + (-4 * L1 * A + 4 * A**2 + L1**2) * ka])  # (23)
    np.testing.assert_allclose(mats.K, K, rtol=1e-12, atol=1e-9)


def test_control_matrix_equals_eq_24(mats):
    Fu = np.array([[1, 1, 1, 1], [-L2 / 2, -L2 / 2, L2 / 2, L2 / 2],
                   [-A + L1 / 2, A - L1 / 2, A - L1 / 2, -A + L1 / 2]])
    np.testing.assert_allclose(mats.Fu, Fu, atol=1e-15)


def test_disturbance_matrices_equal_corrected_eqs_25_26(mats):
    # seed-notes item 2: (25) read in order is the 3x4 matrix with X = (L1^2 k + ka (L1-2a)^2) / (2 L1)
    X = (L1**2 * k + ka * (L1 - 2 * A) ** 2) / (2 * L1)
    Fd = np.array([[k + ka] * 4, [-L2 / 2 * (k + ka)] * 2 + [L2 / 2 * (k + ka)] * 2, [X, -X, -X, X]])
    np.testing.assert_allclose(mats.Fd, Fd, rtol=1e-12, atol=1e-9)
    # (26) with Da in place of k, ka: X' = Da (L1 - 2a)^2 / (2 L1)
    Xd = Da * (L1**2 + 4 * A**2 - 4 * L1 * A) / (2 * L1)
    Fdd = np.array([[Da] * 4, [-L2 / 2 * Da] * 2 + [L2 / 2 * Da] * 2, [Xd, -Xd, -Xd, Xd]])
    np.testing.assert_allclose(mats.Fdd, Fdd, rtol=1e-12, atol=1e-12)


@given(st.floats(-1e-3, 1e-3), st.floats(-1e-2, 1e-2), st.floats(-1e-2, 1e-2))
def test_constraint_4_holds_for_rigid_motion(z, px, py):
    mats = build_matrices(SEED_UPDATED)
    zs = mats.T_spring @ np.array([z, px, py])
    assert zs[0] + zs[2] == pytest.approx(zs[3] + zs[1], abs=1e-15)  # eq. (4)
    # eqs. (1)-(3) recover the generalised coordinates from the spring points
    assert zs.mean() == pytest.approx(z, abs=1e-15)
    assert ((zs[3] - zs[0]) + (zs[2] - zs[1])) / (2 * L2) == pytest.approx(px, abs=1e-13)
    assert ((zs[0] - zs[1]) + (zs[3] - zs[2])) / (2 * L1) == pytest.approx(py, abs=1e-13)


def test_actuator_points_follow_eqs_9_to_12(mats):
    q = np.array([1e-3, 2e-3, -3e-3])
    z = mats.T_spring @ q
    r = A / L1
    expected = [z[0] * (1 - r) + z[1] * r, z[0] * r + z[1] * (1 - r), z[3] * r + z[2] * (1 - r), z[3] * (1 - r) + z[2] * r]
    np.testing.assert_allclose(mats.T_actuator @ q, expected, atol=1e-15)


geometries = st.tuples(st.floats(0.1, 1.0), st.floats(0.1, 1.0), st.floats(0.01, 0.45))


@settings(max_examples=50, deadline=None)
@given(geometries, st.floats(-0.3, 0.3), st.floats(-0.3, 0.3))
def test_any_geometry_gives_consistent_matrices(geo, cx, cy):
    L1_, L2_, a_frac = geo
    p = TableParameters(L1_m=L1_, L2_m=L2_, a_m=a_frac * L1_, com_x_m=cx * L1_, com_y_m=cy * L2_)
    mm = build_matrices(p)
    for Mx in (mm.M, mm.K, mm.D):
        # symmetric to rounding: off-diagonal terms that cancel leave ~1e-16 of the diagonal
        np.testing.assert_allclose(Mx, Mx.T, rtol=1e-12, atol=1e-14 * np.abs(Mx).max())
    assert np.linalg.eigvalsh(mm.M).min() > 0 and np.linalg.eigvalsh(mm.K).min() > 0
    assert np.linalg.eigvalsh(mm.D).min() > -1e-9
    # A rigid motion of the base, carried along by the plate, stretches nothing: Fd d = K q.
    q0 = np.array([1e-3, -2e-3, 3e-3])
    np.testing.assert_allclose(mm.Fd @ (mm.T_spring @ q0), mm.K @ q0, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(mm.Fdd @ (mm.T_spring @ q0), mm.D @ q0, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(mm.Fu, mm.T_actuator.T)


def test_state_space_uses_inverse_mass_matrix_on_inputs():
    # seed-notes item 1: B = [0; M^-1 Fu], acceleration feedthrough M^-1 Fu
    ss = state_space(SEED_UPDATED)
    mm = ss.matrices
    np.testing.assert_allclose(ss.B_u, np.vstack([np.zeros((3, 4)), np.linalg.solve(mm.M, mm.Fu)]))
    C, D = ss.output("generalized_accel")
    np.testing.assert_allclose(D[:, :4], np.linalg.solve(mm.M, mm.Fu))
    C, D = ss.output("actuator_accel")
    np.testing.assert_allclose(D[:, :4], mm.T_actuator @ np.linalg.solve(mm.M, mm.Fu))


@pytest.mark.parametrize("output", ["actuator_accel", "spring_accel", "generalized_accel", "spring_disp"])
def test_state_space_frf_equals_second_order_frf(output):
    p = TableParameters(com_x_m=0.02, com_y_m=-0.01)
    f = np.array([0.7, 5.0, 9.1, 11.0, 40.0, 300.0])
    sys = state_space(p).to_control(output, ("u",))
    H_ss = np.moveaxis(sys.frequency_response(2 * np.pi * f).frdata, -1, 0)
    np.testing.assert_allclose(H_ss, force_response(p, f, output), rtol=1e-8, atol=1e-14)


def _g_pattern(H):
    """Entries of eq. (34): g_a on the diagonal, g_b, g_c, g_d in the seed's pattern."""
    return {
        "a": [H[0, 0], H[1, 1], H[2, 2], H[3, 3]],
        "b": [H[0, 1], H[1, 0], H[2, 3], H[3, 2]],
        "c": [H[0, 2], H[1, 3], H[2, 0], H[3, 1]],
        "d": [H[0, 3], H[1, 2], H[2, 1], H[3, 0]],
    }


def test_transfer_matrix_has_eq_34_symmetry_for_centred_payload():
    from avis.plant import G

    f = np.array([3.0, 9.13, 10.0, 12.2, 50.0])
    for H in G(SEED_UPDATED, f):
        for vals in _g_pattern(H).values():
            np.testing.assert_allclose(vals, vals[0], rtol=1e-9, atol=1e-18)


def test_transfer_matrix_loses_eq_34_symmetry_off_centre():
    from avis.plant import G

    H = G(TableParameters(com_x_m=0.03, com_y_m=-0.02), np.array([10.0]))[0]
    spread = max(np.ptp(np.abs(v)) / np.abs(v).mean() for v in _g_pattern(H).values())
    assert spread > 0.05
    # Reciprocity survives where it applies: the collocated G_sys (force and acceleration at the
    # same points) is symmetric by Maxwell-Betti for any mass distribution.
    from avis.plant import G_sys

    Hs = G_sys(TableParameters(com_x_m=0.03, com_y_m=-0.02), np.array([10.0]))[0]
    np.testing.assert_allclose(Hs, Hs.T, rtol=1e-9, atol=1e-15)


def test_section_4_4_identification():
    # seed-notes item 3: the printed 7282 N/m does not follow from 6.16 Hz; 7218 N/m does.
    assert spring_stiffness_from_heave(6.16, 19.274) == pytest.approx(7218, abs=0.5)
    assert spring_stiffness_from_heave(6.19, 19.274) == pytest.approx(7282, abs=15)
    assert inertia_xx_from_pitch(7.28, 7282, L2) == pytest.approx(0.313, abs=5e-4)
    # 0.2275 from the printed numbers; the seed rounds it up to 0.228 (within 0.3 %).
    assert inertia_yy_from_roll(9.91, 7282, L1) == pytest.approx(0.228, rel=3e-3)


def test_section_4_4_round_trip_through_the_model():
    # With ka = Da = 0 the model's eigenfrequencies are those the identification inverts.
    p = TableParameters(spring_stiffness_N_per_m=7282.0, actuator_stiffness_N_per_m=0.0, actuator_damping_Ns_per_m=0.0)
    fz, fx, fy = (md.undamped_hz for md in modes(p))
    assert spring_stiffness_from_heave(fz, p.mass_kg) == pytest.approx(7282, rel=1e-9)
    assert inertia_xx_from_pitch(fx, 7282, L2) == pytest.approx(0.313, rel=1e-9)
    assert inertia_yy_from_roll(fy, 7282, L1) == pytest.approx(0.228, rel=1e-9)


def test_default_natural_frequencies():
    # seed-notes item 4
    got = [md.undamped_hz for md in modes(SEED_UPDATED)]
    np.testing.assert_allclose(got, [9.13, 10.75, 12.23], atol=0.02)
    assert [md.name for md in modes(SEED_UPDATED)] == ["heave", "pitch_x", "roll_y"]
    assert all(0 < md.damping_ratio < 0.1 for md in modes(SEED_UPDATED))
