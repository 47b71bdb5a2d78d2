"""Tests of avis.tools.identification.frf: MIMO H1, coherences, confidence bands, transmissibility."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from avis.plant import SEED_PRE_UPDATE, SEED_UPDATED, transmissibility
from avis.tools.identification.frf import (
    FrfEstimate,
    default_nperseg,
    effective_averages,
    estimate_frf,
    frf_from_recording,
)
from avis.recording import read_recording
from avis.tools.identification.transmissibility import estimate_transmissibility
from avis.tools.identification.updating import table_frf

from tests.identify_data import simulate_table, write_sim_recording

FS = 2000.0
BAND = (1.0, 100.0)


@pytest.fixture(scope="module")
def clean_sim():
    """All four actuators driven at once by uncorrelated noise, tiny sensor noise, no floor."""
    return simulate_table(SEED_UPDATED, 60.0, FS, seed=11, sensor_noise_rms=1e-5)


@pytest.fixture(scope="module")
def clean_frf(clean_sim):
    return estimate_frf(clean_sim["u"], clean_sim["y"], FS)


def test_h1_agrees_with_the_exact_frf_within_its_confidence_band(clean_frf):
    """Issue 6: on a clean recording with simultaneous excitation of all four actuators the H1
    estimate holds the model's exact (sampled-data) FRF inside its 95 % band on about 95 % of
    the lines of every one of the 16 FRFs."""
    sel = clean_frf.select(BAND)
    exact = table_frf(SEED_UPDATED, sel.freqs_hz, "actuator_accel", sample_rate_hz=FS)
    inside = sel.within_band(exact, level=0.95)
    per_frf = inside.mean(axis=0)
    assert per_frf.min() > 0.85, per_frf
    assert 0.90 < inside.mean() < 0.995  # calibrated: neither too narrow nor far too wide
    # And the band is tight: the estimate is within 3 % of the exact FRF on the diagonal.
    diag = np.abs(sel.H[:, range(4), range(4)] / exact[:, range(4), range(4)] - 1)
    assert np.median(diag) < 0.01


def test_band_is_narrower_than_the_difference_between_updated_and_pre_update_models(clean_frf):
    sel = clean_frf.select((5.0, 20.0))
    other = table_frf(SEED_PRE_UPDATE, sel.freqs_hz, "actuator_accel", sample_rate_hz=FS)
    assert sel.within_band(other).mean() < 0.3


def test_symmetry_of_the_measured_transfer_matrix(clean_frf):
    """Seed eq. (34): the symmetric table gives a symmetric (reciprocal) collocated matrix."""
    sel = clean_frf.select((5.0, 50.0))
    H = sel.H
    rel = np.abs(H - np.swapaxes(H, 1, 2)) / np.abs(H).max(axis=(1, 2), keepdims=True)
    assert np.median(rel) < 0.01


def test_multiple_coherence_is_near_one_for_a_clean_linear_system(clean_frf, clean_sim):
    sel = clean_frf.select((2.0, 100.0))
    assert np.median(sel.multiple_coherence) > 0.999
    # Ordinary coherences of uncorrelated inputs share the output power: with many averages
    # (the sample correlation of the inputs ~ 1 / sqrt(n_d) vanishes) they sum to about the
    # multiple coherence.
    many = estimate_frf(clean_sim["u"], clean_sim["y"], FS, nperseg=1024, band_hz=(20.0, 100.0))
    assert many.n_averages > 200
    total = many.coherence.sum(axis=2)
    assert np.median(np.abs(total - many.multiple_coherence)) < 0.05


def test_single_input_matches_scipy_h1_and_coherence():
    """One input at a time is the special case: H = P_uy / P_uu with scipy's conjugation,
    coherence = scipy.signal.coherence."""
    rng = np.random.default_rng(3)
    u = rng.standard_normal(40000)
    b, a = scipy.signal.butter(2, 0.1)
    y = scipy.signal.lfilter(b, a, u) + 0.1 * rng.standard_normal(u.size)
    est = estimate_frf(u, y, 1000.0, nperseg=1024)
    f, Puy = scipy.signal.csd(u, y, fs=1000.0, nperseg=1024)
    _, Puu = scipy.signal.welch(u, fs=1000.0, nperseg=1024)
    _, coh = scipy.signal.coherence(u, y, fs=1000.0, nperseg=1024)
    np.testing.assert_allclose(est.freqs_hz, f[1:])
    np.testing.assert_allclose(est.H[:, 0, 0], (Puy / Puu)[1:], rtol=1e-9)
    np.testing.assert_allclose(est.coherence[:, 0, 0], coh[1:], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(est.multiple_coherence[:, 0], coh[1:], rtol=1e-9, atol=1e-12)


def test_phase_sign_of_a_pure_delay():
    """A three-sample delay has phase -2 pi f 3 / fs: catches a conjugation mistake."""
    rng = np.random.default_rng(4)
    u = rng.standard_normal((30000, 2))
    y = np.zeros_like(u)
    y[3:, 0] = u[:-3, 0]
    y[:, 1] = 2.0 * u[:, 1]
    est = estimate_frf(u, y, 1000.0, nperseg=512)
    expected = np.exp(-2j * np.pi * est.freqs_hz * 3 / 1000.0)
    np.testing.assert_allclose(est.H[:, 0, 0], expected, atol=0.02)
    np.testing.assert_allclose(est.H[:, 1, 1], 2.0, atol=0.02)
    np.testing.assert_allclose(est.H[:, 0, 1], 0.0, atol=0.03)


def test_band_radius_shrinks_with_averages_and_grows_with_noise():
    rng = np.random.default_rng(5)
    u = rng.standard_normal(2**16)
    radii = {}
    for noise in (0.1, 0.4):
        y = u + noise * rng.standard_normal(u.size)
        for nper in (256, 2048):
            radii[noise, nper] = np.median(estimate_frf(u, y, 1.0, nperseg=nper).band_radius())
    assert radii[0.4, 256] > 3 * radii[0.1, 256]
    assert radii[0.1, 2048] > 2 * radii[0.1, 256]  # fewer averages, wider band


def test_band_coverage_single_input_monte_carlo():
    """The 90 % disc holds the true FRF on about 90 % of lines (F-distribution band)."""
    rng = np.random.default_rng(6)
    u = rng.standard_normal(2**15)
    y = 0.5 * u + 0.5 * rng.standard_normal(u.size)
    est = estimate_frf(u, y, 1.0, nperseg=512, window="boxcar", overlap=0.0)
    inside = est.within_band(np.full(est.H.shape, 0.5), level=0.9).mean()
    assert 0.85 < inside < 0.95


def test_dependent_inputs_are_refused():
    rng = np.random.default_rng(7)
    u1 = rng.standard_normal(20000)
    u = np.column_stack([u1, u1, rng.standard_normal(20000)])
    with pytest.raises(ValueError, match="not independent"):
        estimate_frf(u, u[:, :1] * 2, 1000.0, nperseg=512)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="same number of samples"):
        estimate_frf(np.zeros((100, 1)), np.zeros((99, 1)), 100.0, nperseg=16)
    with pytest.raises(ValueError, match="too few"):
        estimate_frf(np.zeros((20, 1)), np.zeros((20, 1)), 100.0, nperseg=16)
    with pytest.raises(ValueError, match="output_kind"):
        estimate_frf(np.ones((200, 1)), np.ones((200, 1)), 100.0, nperseg=16, output_kind="volts")


def test_effective_averages_and_default_segment():
    # No overlap: exactly the segment count. 50 % Hann: Welch's 1.06 factor.
    assert effective_averages(10 * 512, 512, 0) == pytest.approx(10)
    k = 1 + (100 * 512 - 512) // 256
    assert effective_averages(100 * 512, 512, 256) == pytest.approx(k / 1.055, rel=0.01)
    n = default_nperseg(120000, 2000.0)
    assert n == 16384  # 0.122 Hz lines resolve the 0.7 Hz wide modes
    assert default_nperseg(20000, 2000.0) <= 20000 * 2 // 9


def test_closed_loop_reference_estimate_is_unbiased():
    """With feedback, u = e - K y: the plain H1 is biased towards -1/K; using e as reference
    (H = G_ye G_ue^-1) recovers the plant."""
    rng = np.random.default_rng(8)
    n = 2**16
    e = rng.standard_normal(n)
    v = 2.0 * rng.standard_normal(n)  # output noise
    y = np.zeros(n)
    u = np.zeros(n)
    for i in range(n):  # plant y = 2 u[i-1] + v, controller u = e - 0.3 y
        y[i] = (2.0 * u[i - 1] if i else 0.0) + v[i]
        u[i] = e[i] - 0.3 * y[i]
    plain = estimate_frf(u, y, 1.0, nperseg=256)
    ref = estimate_frf(u, y, 1.0, nperseg=256, references=e)
    true = 2.0 * np.exp(-2j * np.pi * ref.freqs_hz)
    assert ref.within_band(true[:, None, None]).mean() > 0.9
    assert plain.within_band(true[:, None, None]).mean() < 0.2
    assert np.median(np.abs(ref.H[:, 0, 0] - true)) < 0.5 * np.median(np.abs(plain.H[:, 0, 0] - true))


def test_frf_from_recording_and_select(tmp_path, clean_sim):
    path = write_sim_recording(tmp_path / "rec.csv", clean_sim, prefixes=("u", "y"))
    rec = read_recording(path)
    est = frf_from_recording(rec, band_hz=BAND)
    assert isinstance(est, FrfEstimate)
    assert est.H.shape[1:] == (4, 4) and est.input_names == ("u1", "u2", "u3", "u4")
    assert est.freqs_hz[0] >= 1.0 and est.freqs_hz[-1] <= 100.0
    sub = est.select((5.0, 10.0), outputs=[0], inputs=[1, 2])
    assert sub.H.shape[1:] == (1, 2) and sub.output_names == ("y1",) and sub.input_names == ("u2", "u3")
    with pytest.raises(KeyError, match="no column"):
        frf_from_recording(rec, outputs=("y1", "x9"))


def test_measured_transmissibility_matches_the_model_within_its_band():
    """Base excitation only (floor under the springs): 4 z_c / sum(d) as an acceleration ratio
    (seed-notes item 8) agrees with avis.plant.transmissibility inside the band."""
    sim = simulate_table(SEED_PRE_UPDATE, 60.0, FS, seed=12, inputs_active=(), sensor_noise_rms=1e-4,
                         floor_rms_m_per_s2=0.05)
    T = estimate_transmissibility(sim["b"], sim["y"], FS, band_hz=(2.0, 60.0))
    model = transmissibility(SEED_PRE_UPDATE, T.freqs_hz)
    inside = T.within_band(model[:, None, None])[:, 0, 0]
    assert inside.mean() > 0.85
    # The isolation above resonance is measured: -24 dB or better at 40 Hz.
    i40 = np.argmin(np.abs(T.freqs_hz - 40.0))
    assert 20 * np.log10(np.abs(T.H[i40, 0, 0])) < -20


def test_transmissibility_with_forces_as_extra_inputs():
    """Floor and actuators at once: including the forces as inputs removes their share."""
    sim = simulate_table(SEED_UPDATED, 30.0, FS, seed=13, sensor_noise_rms=1e-4, floor_rms_m_per_s2=0.02,
                         force_rms_N=0.5)
    T = estimate_transmissibility(sim["b"], sim["y"], FS, forces=sim["u"], band_hz=(2.0, 60.0))
    assert T.input_names == ("b_mean", "u1", "u2", "u3", "u4")
    model = transmissibility(SEED_UPDATED, T.freqs_hz)
    assert T.within_band(model[:, None, None])[:, 0, 0].mean() > 0.85


def test_h1_on_a_sim_driver_recording_agrees_with_the_exact_frf(tmp_path):
    """The same criterion on a recording of avis.drivers.sim (clean: no floor, no noise, no
    quantization), read through the interchange format."""
    from avis.config import load_payload
    from avis.drivers.sim import FloorSettings, SimSettings
    from avis.drivers.sim.recording import simulate_recording

    cfg = load_payload()
    settings = SimSettings(floor=FloorSettings(kind="none"), noise_m_per_s2_rms=0.0, quantize=False)
    path = simulate_recording(cfg, settings, 30.0, FS, "random", 3, tmp_path / "clean.csv")
    est = frf_from_recording(read_recording(path), band_hz=BAND)
    exact = table_frf(cfg.table, est.freqs_hz, "actuator_accel", sample_rate_hz=FS)
    inside = est.within_band(exact)
    assert inside.mean(axis=0).min() > 0.85 and 0.9 < inside.mean() < 0.995


def test_multisine_lines_are_estimated_without_leakage():
    """A multisine with a whole number of periods per segment: the estimator switches to the
    rectangular window, keeps only the excited lines and is exact there (no leakage), even at
    a lightly damped resonance where the Hann estimate would be biased."""
    fs, period = 1000.0, 1000
    lines = np.arange(3, 300, 3)  # every third line of the 1 Hz grid
    rng = np.random.default_rng(9)
    spec = np.zeros(period // 2 + 1, complex)
    spec[lines] = np.exp(1j * rng.uniform(0, 2 * np.pi, lines.size))
    one = np.fft.irfft(spec, n=period)
    u = np.tile(one, 40)
    sysc = scipy.signal.lti([1.0], [1.0, 2 * 0.01 * 2 * np.pi * 30, (2 * np.pi * 30) ** 2])
    _, y, _ = scipy.signal.lsim(sysc, u, np.arange(u.size) / fs)
    u, y = u[5 * period:], y[5 * period:]  # steady state
    est = estimate_frf(u, y, fs, nperseg=4 * period)
    assert est.line_spectrum and est.nperseg == 4 * period
    np.testing.assert_allclose(np.diff(est.freqs_hz), 3.0)
    # lsim interpolates u linearly between samples: the exact sampled FRF is the first-order-
    # hold discretisation's.
    num, den, _ = scipy.signal.cont2discrete((sysc.num, sysc.den), 1 / fs, method="foh")
    _, exact = scipy.signal.freqz(num.ravel(), den, worN=est.freqs_hz, fs=fs)
    np.testing.assert_allclose(est.H[:, 0, 0], exact, rtol=1e-3)


def test_shared_multisine_lines_on_several_inputs_are_refused_with_the_reason():
    """The same multisine lines on four inputs, repeated identically: rank-one G_uu."""
    fs, period = 1000.0, 1000
    rng = np.random.default_rng(10)
    sig = []
    for _ in range(2):
        spec = np.zeros(period // 2 + 1, complex)
        spec[np.arange(2, 300, 2)] = np.exp(1j * rng.uniform(0, 2 * np.pi, 149))
        sig.append(np.tile(np.fft.irfft(spec, n=period), 20))
    u = np.column_stack(sig)
    with pytest.raises(ValueError, match="not independent at each line.*new random-phase multisine every period"):
        estimate_frf(u, u @ np.array([[1.0, 0.5], [0.2, 1.0]]), fs, nperseg=2 * period)
