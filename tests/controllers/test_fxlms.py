from __future__ import annotations

import numpy as np
import pytest

from avis.config import load_payload
from avis.controllers import design_controllers
from avis.controllers.fxlms import FxlmsFeedforward, FxlmsSpec, secondary_path
from avis.controllers.sampled import closed_loop_matrix, discrete_plant
from avis.controllers.spec import DesignError
from avis.drivers.sim.plant import SimulatedPlant

RATE = 2000.0


@pytest.fixture(scope="module")
def setup():
    cfg = load_payload(None)
    fb = design_controllers(cfg, RATE).make("loop_shaping")
    return cfg, fb


def test_model_weights_are_the_mounts_stiffness_and_damping(setup):
    cfg, fb = setup
    fx = FxlmsFeedforward(cfg.table, RATE, fb)
    p = cfg.table
    heave_k = p.springs_N_per_m.sum() + 4 * p.actuator_stiffness_N_per_m
    np.testing.assert_allclose(fx.model_weights[0], [-heave_k, -4 * p.actuator_damping_Ns_per_m], rtol=1e-9)
    assert np.all(fx.weights == 0)


def test_secondary_path_is_stable_and_is_the_tables_force_response_without_feedback(setup):
    cfg, fb = setup
    S = secondary_path(cfg.table, RATE, fb)
    assert np.max(np.abs(np.linalg.eigvals(np.asarray(S.A)))) < 1
    # without feedback it is the table's generalized-force response (seed eq. 20), one sample
    # and the hold late (in magnitude: nothing)
    S0 = secondary_path(cfg.table, RATE, None)
    f = np.array([3.0, 20.0])
    z = np.exp(2j * np.pi * f / RATE)
    h = np.array([np.asarray(S0(zi))[0, 0] for zi in z])
    from avis.plant import force_response
    from avis.plant.model import build_matrices
    G = force_response(cfg.table, f, "generalized_accel") @ np.linalg.pinv(build_matrices(cfg.table).Fu)
    np.testing.assert_allclose(np.abs(h), np.abs(G[:, 0, 0]), rtol=0.01)


def test_without_floor_motion_the_weights_do_not_move(setup):
    cfg, fb = setup
    fx = FxlmsFeedforward(cfg.table, RATE, fb)
    zero = np.zeros(4)
    for _ in range(int(10 * RATE)):
        out = fx.step(zero, zero)
    assert np.all(fx.weights == 0) and np.all(out == 0)
    assert fx.step(zero, zero) is out  # the same preallocated array


def test_learns_the_heave_stiffness_on_the_simulated_table(setup):
    """40 s on the simulated plant (its noise, the loop shaping closed): the heave stiffness
    weight reaches 80 % of the model's from zero, and the force stays well inside the limit."""
    cfg, fb = setup
    fx = FxlmsFeedforward(cfg.table, RATE, fb)
    plant = SimulatedPlant(cfg, RATE, None, 1)
    y, b = plant.accel_m_per_s2.copy(), plant.base_accel_m_per_s2.copy()
    peak = 0.0
    for _ in range(int(40 * RATE)):
        v = fb.step(y)
        u = v + fx.step(b, y)
        peak = max(peak, float(np.abs(u).max()))
        y, b = (a.copy() for a in plant.step(u))
    ratio = fx.weights[0, 0] / fx.model_weights[0, 0]
    assert 0.8 < ratio < 1.1, ratio
    assert peak < 2.0


@pytest.mark.parametrize("key,value", [("step", 0.0), ("step", 1.5), ("leakage", -0.1), ("power_time_s", 0.0),
                                       ("regularization", 0.0)])
def test_bad_settings_are_refused_naming_the_key(key, value):
    with pytest.raises(DesignError, match=f"controllers.fxlms.{key}"):
        FxlmsSpec(**{key: value})
