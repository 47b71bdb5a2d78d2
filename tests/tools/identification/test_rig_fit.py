"""The rig's time-domain model: simulator against scipy's ODE solver, equation-error fit (rig_fit.py)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from avis.tools.identification import excitation as ex
from avis.tools.identification.rig_fit import RigModel, fit_equation_error, held_out_error, simulate
from tests.tools.rig_data import D, FS, GAIN, K, MASS, simulate_rig, simulate_rig_ivp

TRUE = RigModel(MASS, K, D, GAIN)


@pytest.fixture(scope="module")
def short_input() -> np.ndarray:
    return 0.01 * ex.band_limited_noise(3, FS, (0.5, 60), seed=7).signal


def test_simulator_converges_to_solve_ivp_at_second_order(short_input):
    model = replace(TRUE, cubic_N_per_m3=3e5)
    ref = simulate_rig_ivp(short_input, k3=3e5)
    errs = [np.sqrt(np.mean((simulate(model, short_input, FS, oversample=R) - ref) ** 2)) / np.std(ref)
            for R in (2, 4, 8)]
    assert errs[1] < 2e-3  # the tool's default oversampling: 0.2 % of the response
    assert errs[0] / errs[1] > 3 and errs[1] / errs[2] > 3  # halving the step quarters the error


def test_linear_path_matches_nonlinear_recursion_and_friction_path(short_input):
    lin = simulate(TRUE, short_input, FS)
    tiny = simulate(replace(TRUE, cubic_N_per_m3=1e-30), short_input, FS)
    np.testing.assert_allclose(tiny, lin, atol=1e-9 * np.std(lin))
    ref = simulate_rig_ivp(short_input, fc=1.0, v_s=1e-2)
    fr = simulate(replace(TRUE, coulomb_N=1.0, friction_velocity_m_per_s=1e-2), short_input, FS, oversample=8)
    assert np.sqrt(np.mean((fr - ref) ** 2)) / np.std(ref) < 5e-3


def test_acceleration_output_is_the_second_derivative(short_input):
    x = simulate(TRUE, short_input, FS, oversample=8)
    a = simulate(TRUE, short_input, FS, oversample=8, output="accel")
    # Spectral second derivative over the middle of the record (away from the ends).
    X = np.fft.rfft(x)
    w = 2 * np.pi * np.fft.rfftfreq(x.size, 1 / FS)
    a_fd = np.fft.irfft(-(w**2) * X, x.size)
    mid = slice(100, -100)
    assert np.std(a[mid] - a_fd[mid]) < 0.05 * np.std(a[mid])


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_equation_error_fit_recovers_the_rig_with_its_cubic_spring(noise):
    u = 0.01 * ex.band_limited_noise(24, FS, (0.5, 60), seed=2).signal
    x = simulate_rig(u, k3=3e5)
    y = x + noise * np.std(x) * np.random.default_rng(1).standard_normal(x.size)
    start = RigModel(MASS, 1.2 * K, 0.7 * D, 0.8 * GAIN)
    fit = fit_equation_error(u - u.mean(), y - y.mean(), FS, start, effects=["cubic_stiffness"])
    tol = 0.002 if noise == 0 else 0.03
    m = fit.model
    assert m.stiffness_N_per_m == pytest.approx(K, rel=tol)
    assert m.input_gain_N_per_unit == pytest.approx(GAIN, rel=tol)
    assert m.cubic_N_per_m3 == pytest.approx(3e5, rel=3 * tol)
    assert m.damping_Ns_per_m == pytest.approx(D, rel=10 * tol)
    assert m.mass_kg == MASS  # fixed
    assert fit.std["cubic_N_per_m3"] > 0


def test_linear_fit_of_a_nonlinear_rig_simulates_worse_than_the_cubic_one():
    u = 0.01 * ex.band_limited_noise(24, FS, (0.5, 60), seed=3).signal
    y = simulate_rig(u, k3=3e5)
    ne = 2 * u.size // 3
    start = RigModel(MASS, K, D, GAIN)
    lin = fit_equation_error(u[:ne], y[:ne], FS, start)
    cub = fit_equation_error(u[:ne], y[:ne], FS, start, effects=["cubic_stiffness"])
    e_lin = held_out_error(lin.model, u, y, FS, ne, u.size, warmup=500)
    e_cub = held_out_error(cub.model, u, y, FS, ne, u.size, warmup=500)
    assert e_cub.nrmse < 0.01 < 0.1 < e_lin.nrmse


def test_mass_and_gain_are_never_both_free():
    with pytest.raises(ValueError, match="without both"):
        fit_equation_error(np.ones(100), np.ones(100), FS, TRUE, free=("mass_kg", "input_gain_N_per_unit"))
