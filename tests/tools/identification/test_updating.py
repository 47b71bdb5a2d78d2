"""Tests of avis.tools.identification.updating: the response function method and the generic fitter."""
from __future__ import annotations

import numpy as np
import pytest

from avis.plant import SEED_PRE_UPDATE, SEED_UPDATED, TableParameters, force_response
from avis.tools.identification.frf import FrfEstimate, estimate_frf
from avis.tools.identification.updating import (
    PARAMETER_NAMES,
    UpdateResult,
    fit_frf_model,
    get_parameter,
    relative_misfit,
    set_parameters,
    table_frf,
    table_frf_jacobian,
    update_parameters,
)

from tests.identify_data import simulate_table

FS = 2000.0
TRUE_PRE = {"k": 7282.0, "ka": 10200.0, "Da": 20.7}
TRUE_UPD = {"k": 6958.0, "ka": 8902.0, "Da": 20.0}


def exact_frf(p: TableParameters, freqs: np.ndarray, output_kind: str = "actuator_accel",
              rel_std: float = 0.0) -> FrfEstimate:
    """An analyser-style FRF (continuous model), optionally with a known relative std."""
    H = force_response(p, freqs, output_kind)
    std = np.maximum(rel_std * np.abs(H), 1e-30 if rel_std == 0 else 0.0)
    shape = H.shape
    return FrfEstimate(freqs_hz=freqs, H=H, coherence=np.ones(shape), multiple_coherence=np.ones(shape[:2]),
                       n_averages=100.0, H_std=std, output_kind=output_kind, sample_rate_hz=None)


@pytest.fixture(scope="module")
def noisy_pre_update_frf():
    """Truth = the seed's pre-update values, with sensor noise and floor motion."""
    sim = simulate_table(SEED_PRE_UPDATE, 60.0, FS, seed=21, sensor_noise_rms=1e-3, floor_rms_m_per_s2=0.01)
    return estimate_frf(sim["u"], sim["y"], FS)


@pytest.fixture(scope="module")
def noisy_updated_frf():
    sim = simulate_table(SEED_UPDATED, 60.0, FS, seed=22, sensor_noise_rms=1e-3, floor_rms_m_per_s2=0.01)
    return estimate_frf(sim["u"], sim["y"], FS)


def _check_recovery(res: UpdateResult, truth: dict[str, float]) -> None:
    for name, true in truth.items():
        err = res.values[name] - true
        assert abs(err) / true < 0.02, (name, res.values[name], true)
        # The reported standard deviation covers the error (3 sigma).
        assert abs(err) < 3.0 * res.std[name], (name, err, res.std[name])
        assert res.std[name] < 0.01 * true  # and it is a useful precision, not a blanket


def test_recovers_pre_update_values_from_the_updated_start(noisy_pre_update_frf):
    """Issue 6, first criterion."""
    res = update_parameters(noisy_pre_update_frf, SEED_UPDATED)
    assert res.names == ("k", "ka", "Da")
    _check_recovery(res, TRUE_PRE)
    assert res.residual_after < 0.5 * res.residual_before
    assert res.per_frf_after.shape == (4, 4)
    assert np.all(res.per_frf_after <= res.per_frf_before + 1e-9)
    assert 0.8 < res.chi2_after < 1.5  # the model explains the data down to the noise
    assert res.chi2_before > 5 * res.chi2_after


def test_recovers_updated_values_from_the_pre_update_start(noisy_updated_frf):
    """Issue 6, 'or vice versa'."""
    res = update_parameters(noisy_updated_frf, SEED_PRE_UPDATE)
    _check_recovery(res, TRUE_UPD)
    assert res.params.actuator_stiffness_N_per_m == pytest.approx(res.values["ka"])


def test_k_and_ka_are_negatively_correlated(noisy_pre_update_frf):
    """Heave and pitch see k + ka only; roll separates them through (L1 - 2a)^2 (eq. 23), so
    the estimates are strongly, but not perfectly, negatively correlated."""
    res = update_parameters(noisy_pre_update_frf, SEED_UPDATED)
    c = res.corr[0, 1]
    assert -0.99 < c < -0.5
    np.testing.assert_allclose(res.corr, res.corr.T)
    np.testing.assert_allclose(np.diag(res.corr), 1.0)


def test_continuous_model_ignores_sampling_and_is_biased_on_recordings(noisy_pre_update_frf):
    """The sampled-data model matters: the continuous model fits a recording worse."""
    zoh = update_parameters(noisy_pre_update_frf, SEED_UPDATED, band_hz=(2.0, 40.0))
    cont = update_parameters(noisy_pre_update_frf, SEED_UPDATED, band_hz=(2.0, 40.0), sampling="continuous")
    assert cont.chi2_after > 3 * zoh.chi2_after


def test_all_eight_parameters_from_exact_frfs():
    """Mass line, resonances and roll geometry make all eight parameters identifiable."""
    truth = SEED_PRE_UPDATE.with_(mass_kg=21.0, inertia_xx_kgm2=0.34, inertia_yy_kgm2=0.25, com_x_m=0.012,
                                  com_y_m=-0.008)
    f = np.linspace(1.0, 100.0, 600)
    names = ("k", "ka", "Da", "m", "Jxx", "Jyy", "com_x", "com_y")
    res = update_parameters(exact_frf(truth, f), SEED_UPDATED, names=names, weights="relative")
    for n in names:
        assert res.values[n] == pytest.approx(get_parameter(truth, n), rel=1e-5, abs=1e-7), n
    assert res.residual_after < 1e-6
    assert res.fit.identifiable


def test_spring_point_displacement_frfs_as_in_section_5():
    """The seed measured at the spring points (u_i -> z_j, eq. 34): same updating."""
    f = np.linspace(2.0, 60.0, 300)
    data = exact_frf(SEED_PRE_UPDATE, f, "spring_disp", rel_std=0.01)
    res = update_parameters(data, SEED_UPDATED)
    for n, v in TRUE_PRE.items():
        assert res.values[n] == pytest.approx(v, rel=1e-6)


def test_analytic_jacobian_matches_finite_differences():
    p = SEED_UPDATED.with_(com_x_m=0.01)
    f = np.array([3.0, 9.5, 11.0, 40.0])
    names = tuple(PARAMETER_NAMES)
    J = table_frf_jacobian(p, names, f)
    for i, n in enumerate(names):
        v = get_parameter(p, n)
        h = 1e-6 * (abs(v) or 1e-2)
        num = (table_frf(set_parameters(p, {n: v + h}), f) - table_frf(set_parameters(p, {n: v - h}), f)) / (2 * h)
        np.testing.assert_allclose(J[i], num, rtol=1e-4, atol=1e-6 * np.abs(num).max())


def test_sampled_model_tends_to_the_continuous_one_at_high_rate():
    f = np.linspace(1.0, 50.0, 50)
    cont = table_frf(SEED_UPDATED, f)
    fast = table_frf(SEED_UPDATED, f, sample_rate_hz=1e6)
    slow = table_frf(SEED_UPDATED, f, sample_rate_hz=2000.0)
    assert relative_misfit(fast, cont) < 1e-3
    assert relative_misfit(slow, cont) > 10 * relative_misfit(fast, cont)


def test_k_scales_unequal_springs_together():
    p = SEED_UPDATED.with_(spring_stiffness_N_per_m=(6000.0, 7000.0, 8000.0, 7000.0))
    q = set_parameters(p, {"k": 14000.0})
    np.testing.assert_allclose(q.springs_N_per_m, 2 * p.springs_N_per_m)
    assert get_parameter(q, "spring_stiffness_N_per_m") == pytest.approx(14000.0)


def test_custom_model_callable_extends_the_fit():
    """An extended model (here: every force 10 % weaker) passed as ``model``: the fitter uses
    it, so a gain error is not misread as stiffness."""
    f = np.linspace(2.0, 80.0, 300)
    data = exact_frf(SEED_PRE_UPDATE, f, rel_std=0.01)
    data = FrfEstimate(**{**data.__dict__, "H": 0.9 * data.H})
    plain = update_parameters(data, SEED_UPDATED)
    extended = update_parameters(data, SEED_UPDATED, model=lambda p, fr: 0.9 * force_response(p, fr))
    assert extended.values["k"] == pytest.approx(7282.0, rel=1e-5)
    assert extended.residual_after < 1e-6 < plain.residual_after


def test_generic_fitter_on_a_one_dof_model():
    """fit_frf_model knows nothing of the table: a mass-spring-damper accelerance."""
    f = np.linspace(1.0, 30.0, 400)
    s = 2j * np.pi * f

    def model(x):
        m, k, c = x
        return s**2 / (m * s**2 + c * s + k)

    rng = np.random.default_rng(1)
    true = np.array([2.0, 8000.0, 15.0])
    H = model(true)
    sigma = 0.01 * np.abs(H)
    Hn = H + sigma / np.sqrt(2) * (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size))
    res = fit_frf_model(Hn, model, [1.5, 6000.0, 30.0], names=("m", "k", "c"), weights=1 / sigma,
                        bounds=([0.1, 100.0, 0.0], [10.0, 1e5, 100.0]))
    assert res.success
    z = (res.values - true) / res.std
    assert np.all(np.abs(z) < 4)
    assert 0.7 < res.chi2_after < 1.3
    assert res.as_dict()["k"]["value"] == pytest.approx(8000.0, rel=0.01)


def test_unidentifiable_combination_is_flagged():
    """Scaling m, k and c together leaves a mass-normalised FRF unchanged."""
    f = np.linspace(1.0, 30.0, 100)
    s = 2j * np.pi * f

    def model(x):
        m, k, c = x
        return m * s**2 / (m * s**2 + c * s + k)

    res = fit_frf_model(model(np.array([2.0, 8000.0, 15.0])), model, [2.0, 8000.0, 15.0], names=("m", "k", "c"))
    assert not res.identifiable


def test_errors_name_the_problem(noisy_pre_update_frf):
    with pytest.raises(ValueError, match="unknown updating parameter 'q'"):
        update_parameters(noisy_pre_update_frf, SEED_UPDATED, names=("k", "q"))
    with pytest.raises(ValueError, match="nothing to fit"):
        update_parameters(noisy_pre_update_frf, SEED_UPDATED, band_hz=(2000.0, 3000.0))
    with pytest.raises(ValueError, match="named twice"):
        update_parameters(noisy_pre_update_frf, SEED_UPDATED, names=("k", "spring_stiffness_N_per_m"))
    with pytest.raises(ValueError, match="sampling"):
        update_parameters(noisy_pre_update_frf, SEED_UPDATED, sampling="foh")


def test_summary_is_json_ready(noisy_pre_update_frf):
    import json

    res = update_parameters(noisy_pre_update_frf, SEED_UPDATED, band_hz=(2.0, 60.0))
    doc = json.loads(json.dumps(res.summary()))
    assert set(doc["parameters"]) == {"k", "ka", "Da"}
    assert doc["parameters"]["k"]["field"] == "spring_stiffness_N_per_m"
    assert doc["band_hz"][0] >= 2.0 and doc["band_hz"][1] <= 60.0


def test_sampled_model_matches_the_sim_driver_exactly():
    """The contract between identification and simulation: tools.updating.sampled_frf and
    avis.drivers.sim's exact sampled FRF describe the same readings (integrating ADC)."""
    from avis.config import load_payload
    from avis.drivers.sim import FloorSettings, SimSettings, SimulatedPlant

    cfg = load_payload()
    plant = SimulatedPlant(cfg, FS, SimSettings(floor=FloorSettings(kind="none"), noise_m_per_s2_rms=0.0, quantize=False))
    f = np.array([1.0, 9.3, 11.0, 40.0, 300.0, 900.0])
    sim = plant.frf(f)[:, :4, :4]
    ours = table_frf(cfg.table, f, sample_rate_hz=FS)
    np.testing.assert_allclose(ours, sim, rtol=0, atol=1e-9 * np.abs(sim).max())


@pytest.mark.parametrize("sensor", ["point", "average"])
def test_both_sensor_samplings_are_identified(sensor):
    """Data sampled at the instant or averaged over the interval: the matching model recovers
    the truth, the other one fits visibly worse."""
    sim = simulate_table(SEED_PRE_UPDATE, 20.0, FS, seed=23, sensor_noise_rms=1e-4, sensor=sensor)
    frf = estimate_frf(sim["u"], sim["y"], FS)
    other = {"point": "average", "average": "point"}[sensor]
    right = update_parameters(frf, SEED_UPDATED, sensor=sensor)
    wrong = update_parameters(frf, SEED_UPDATED, sensor=other)
    for n, v in TRUE_PRE.items():
        assert right.values[n] == pytest.approx(v, rel=0.01)
    assert wrong.chi2_after > 2 * right.chi2_after
    with pytest.raises(ValueError, match="sensor sampling"):
        update_parameters(frf, SEED_UPDATED, sensor="sigma")


def test_sampled_frf_of_a_double_integrator_both_paths():
    """x'' = u has a defective A (Jordan block): the expm path; a slightly damped one the modal
    path. Point sampling of x gives the textbook ZOH result T^2 (z + 1) / (2 (z - 1)^2)."""
    from avis.tools.identification.updating import sampled_frf

    T, f = 0.01, np.array([0.5, 3.0, 20.0])
    z = np.exp(2j * np.pi * f * T)
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    D = np.zeros((1, 1))
    exact = T**2 * (z + 1) / (2 * (z - 1) ** 2)
    np.testing.assert_allclose(sampled_frf(A, B, C, D, f, 1 / T, "point")[:, 0, 0], exact, rtol=1e-9)
    A2 = np.array([[0.0, 1.0], [-1e-6, -1e-6]])  # diagonalizable, nearly the same system
    np.testing.assert_allclose(sampled_frf(A2, B, C, D, f, 1 / T, "point")[:, 0, 0], exact, rtol=1e-4)
    # Averaging x over the interval: the mean of the ramp/parabola, one sample later.
    avg = sampled_frf(A, B, C, D, f, 1 / T, "average")[:, 0, 0]
    avg2 = sampled_frf(A2, B, C, D, f, 1 / T, "average")[:, 0, 0]
    np.testing.assert_allclose(avg2, avg, rtol=1e-4)
