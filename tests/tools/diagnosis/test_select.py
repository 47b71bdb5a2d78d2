"""Selection and localisation on synthetic FRF data with a known noise model (fast, no simulator)."""
from __future__ import annotations

import numpy as np
import pytest

from avis.plant import SEED_UPDATED
from avis.tools.diagnosis.data import FrfData, Segment
from avis.tools.diagnosis.effects import EffectInstance, LevelStats, base_values, null_instance
from avis.tools.diagnosis.localise import COMBINATIONS, localise, mismatch_table
from avis.tools.diagnosis.select import BASE_SET, Candidate, Fit, Problem, all_single_effects

P = SEED_UPDATED
FS = 2000.0
N_D = 20.0  # averages per half


def synthetic(effects=(), seed=0, sigma=2e-3, nf=400) -> FrfData:
    """H = model + complex Gaussian error with the H1 covariance for G_nn = s^2 I, G_uu = I."""
    f = np.linspace(1.0, 800.0, nf)
    levels = LevelStats(np.array([[1e-5] * 4, [2.5e-5] * 4, [5e-5] * 4]),
                        np.array([[8e-4] * 4, [1.6e-3] * 4, [3e-3] * 4]), np.array([0.5, 1.0, 2.0]))
    from avis.tools.diagnosis.effects import frf

    H0 = frf(P, base_values(P), list(effects), f, levels, sample_rate_hz=FS)
    H0 = np.broadcast_to(H0, (3,) + H0.shape[1:])
    rng = np.random.default_rng(seed)
    sd = sigma / np.sqrt(N_D - 4)
    noise = sd * (rng.standard_normal((3, 2, nf, 4, 4)) + 1j * rng.standard_normal((3, 2, nf, 4, 4))) / np.sqrt(2)
    H = H0[:, None] + noise
    eye = np.broadcast_to(np.eye(4, dtype=complex), (3, 2, nf, 4, 4))
    return FrfData(freqs_hz=f, H=H, A=eye * np.sqrt(N_D - 4) / sigma, B=eye.copy(), noise=eye * sigma**2,
                   Suu=eye.copy(), H_level=H.mean(axis=1), H_level_std=np.full((3, nf, 4, 4), sd / np.sqrt(2)),
                   n_averages=N_D, segments=tuple(Segment(i, i + 1, lv) for i, lv in enumerate((0.5, 1.0, 2.0))),
                   levels=levels, sample_rate_hz=FS, nperseg=2000)


def layer1(prob: Problem) -> Fit:
    return prob.fit_candidate(Candidate(BASE_SET), np.zeros(3), prob.nominal)


def test_exact_model_sits_on_the_noise_floor_and_compression_is_exact():
    data = synthetic()
    prob = Problem(data, P, kernel_oversample=2)
    prob.low = prob.low[:0]  # synthetic data have no leakage
    Hm = prob.model(prob.nominal, [])
    chi2 = prob.chi2(Hm)
    n = 2 * prob.AHB.size
    assert chi2 / n == pytest.approx(1.0, abs=0.02)
    direct = 2.0 * float(np.sum(np.abs(prob.whitened(Hm, (0, 1))) ** 2))
    assert chi2 == pytest.approx(direct, rel=1e-9)
    assert prob.relative(chi2) / prob.noise_floor == pytest.approx(1.0, abs=0.01)


def test_score_test_ranks_the_true_effect_first_and_the_fit_recovers_it():
    data = synthetic([null_instance("actuator_gain", 2, gain=1.003)], seed=1)
    prob = Problem(data, P)
    prob.low = prob.low[:0]
    cur = layer1(prob)
    scores = sorted(((prob.score_test(cur, n, c)[0], n, c) for n, c in all_single_effects()), reverse=True)
    assert scores[0][1:] == ("actuator_gain", 2)
    cand = cur.candidate.with_effect("actuator_gain", 2)
    fit = prob.fit_candidate(cand, prob.start_vector(cand, cur, {}), prob.nominal)
    assert fit.effects[0].values["gain"] == pytest.approx(1.003, abs=3e-4)
    assert cur.heldout_chi2 - fit.heldout_chi2 > 100 * prob.penalty
    assert fit.std["actuator_gain[2].gain"] > 0


def test_on_clean_data_no_candidate_improves_held_out_chi2_much():
    data = synthetic(seed=2)
    prob = Problem(data, P)
    prob.low = prob.low[:0]
    cur = layer1(prob)
    for name, ch in (("time_delay", None), ("sensor_gain", 1), ("com_offset", None)):
        cand = cur.candidate.with_effect(name, ch)
        red, init = prob.score_test(cur, name, ch)
        fit = prob.fit_candidate(cand, prob.start_vector(cand, cur, {(name, ch): init}), prob.nominal, full=False)
        # Extra parameters fitted to noise do not help on the other half (beyond a few chi^2).
        assert cur.heldout_chi2 - fit.heldout_chi2 < 4 * prob.penalty


def test_localisation_puts_a_twist_mode_in_the_twist_combination():
    flex = EffectInstance("plate_flex", None, {"frequency_hz": 300.0, "damping_ratio": 0.03, "inv_modal_mass_per_kg": 0.002})
    data = synthetic([flex], seed=3)
    prob = Problem(data, P)
    prob.low = prob.low[:0]
    loc = localise(prob, prob.model(prob.nominal, []))
    assert COMBINATIONS[int(np.argmax(loc.combination_band.sum(axis=1)))] == "twist"
    top = mismatch_table(loc)[0]
    assert top["where"] == "twist" and top["band_hz"][0] <= 300.0 <= top["band_hz"][1]
    assert loc.combination_band[:3].max() < 1.5  # rigid combinations stay at the noise
