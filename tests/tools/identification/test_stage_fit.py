"""The stage's closed-loop model (tools/identification/stage_fit.py): the loop simulation against an
exact recursion, and the bias of least squares under closed loop that the instrumental fit removes."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from avis.tools.identification.stage_fit import (Loop, StageModel, fit_stage, inverse_force, regressors,
                                                 simulate_loop)
from tests.tools.stage_data import DAMPING, FORCE_NOISE, FS, GAIN, KD, KP, MASS, QUANTUM, V_S, reference


def test_loop_simulation_matches_the_exact_zero_order_hold_recursion():
    """A linear stage in its PD loop: the midpoint substeps against the exact discretisation (expm)."""
    model, loop = StageModel(MASS, DAMPING, GAIN), Loop(KP, KD)
    r = reference(2.0, seed=7)
    noise = FORCE_NOISE * np.random.default_rng(3).standard_normal(r.size)
    run = simulate_loop(model, loop, r, FS, substeps=20, force_noise=noise)
    A = np.array([[0.0, 1.0], [0.0, -DAMPING / MASS]])
    aug = np.zeros((3, 3))
    aug[:2, :2], aug[1, 2] = A, 1.0 / MASS
    E = scipy.linalg.expm(aug / FS)
    Phi, G = E[:2, :2], E[:2, 2]
    z, e_prev, xs = np.array([r[0], 0.0]), None, []
    for k in range(r.size):
        e = r[k] - z[0]
        u = KP * e + (KD * FS * (e - e_prev) if e_prev is not None else 0.0)
        e_prev = e
        xs.append(z[0])
        z = Phi @ z + G * (GAIN * u + noise[k])
    err = run.x - np.array(xs)
    assert np.sqrt(np.mean(err**2)) < 1e-4 * np.std(r - np.mean(r))  # 0.01 % of the motion
    assert np.sqrt(np.mean(err**2)) < 1e-3 * np.std(r - run.x)  # and 0.1 % of the servo error


def test_inverse_model_of_a_mass_is_exact_at_the_samples():
    """(x_(k+1) - 2 x_k + x_(k-1)) fs^2 = (F_(k-1) + F_k) / (2 m) for a zero-order-held force on a free mass."""
    m = StageModel(MASS, 0.0, GAIN)
    r = reference(1.0, seed=2)
    run = simulate_loop(m, Loop(KP, KD), r, FS, substeps=40)
    reg = regressors(run.u, run.x, FS)
    assert np.max(np.abs(inverse_force(m, reg) - reg.u)) < 1e-4 * np.max(np.abs(reg.u))


def test_closed_loop_biases_least_squares_and_the_instruments_remove_it():
    """On a closed-loop record (force noise, 0.1 um encoder) least squares gets the mass about 5 % low;
    instrumental variables from the recorded reference get it within 1 %."""
    r = reference(30.0, seed=1)
    true = StageModel(MASS, DAMPING, GAIN, coulomb_N=3.0, friction_velocity_m_per_s=V_S)
    loop = Loop(KP, KD)
    noise = FORCE_NOISE * np.random.default_rng(101).standard_normal(r.size)
    run = simulate_loop(true, loop, r, FS, substeps=20, force_noise=noise, quantum_m=QUANTUM)
    start = StageModel(1.25 * MASS, 1.25 * DAMPING, GAIN, friction_velocity_m_per_s=1e-3)

    def instruments(model: StageModel):
        sim = simulate_loop(model, loop, r, FS, substeps=4)
        return regressors(sim.u, sim.x, FS)

    free = ["mass_kg", "damping_Ns_per_m"]
    ls = fit_stage(run.u, run.x_read, FS, start, free=free, effects=["coulomb_friction"])
    iv = fit_stage(run.u, run.x_read, FS, start, free=free, effects=["coulomb_friction"], instruments=instruments,
                   iterations=2)
    assert ls.method == "equation_error" and iv.method == "instrumental"
    bias_ls = ls.model.mass_kg / MASS - 1
    assert -0.08 < bias_ls < -0.03, bias_ls  # measured: -5.3 %
    assert iv.model.mass_kg == pytest.approx(MASS, rel=0.01)
    assert iv.model.coulomb_N == pytest.approx(3.0, rel=0.02)
    assert iv.model.damping_Ns_per_m == pytest.approx(DAMPING, rel=0.1)
    with pytest.raises(ValueError, match="gain / m"):
        fit_stage(run.u, run.x_read, FS, start, free=["mass_kg", "input_gain_N_per_unit"])
