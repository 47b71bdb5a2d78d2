"""Excitation signals, period detection and the best linear approximation (tools/identification/excitation.py)."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.tools.identification import excitation as ex

FS = 1000.0


def _band_share(x: np.ndarray, band: tuple[float, float], fs: float = FS) -> float:
    f, P = scipy.signal.welch(x, fs, nperseg=1024)
    m = (f >= band[0]) & (f <= band[1])
    return float(P[m].sum() / P.sum())


def test_multisine_excites_exactly_its_lines_with_unit_rms():
    e = ex.multisine(1000, 3, FS, (5, 100), seed=1)
    one = e.signal[:1000]
    np.testing.assert_allclose(e.signal[1000:2000], one)  # periodic
    spec = np.abs(np.fft.rfft(one))
    on = np.zeros(spec.size, bool)
    on[e.excited_lines] = True
    assert e.excited_lines.min() == 5 and e.excited_lines.max() == 100
    assert spec[~on].max() < 1e-9 * spec[on].min()
    np.testing.assert_allclose(spec[on], spec[on][0], rtol=1e-9)  # flat amplitude spectrum
    assert np.sqrt(np.mean(e.signal**2)) == pytest.approx(1.0)


def test_schroeder_phases_give_a_lower_crest_factor_than_random_phases():
    crest = lambda x: np.max(np.abs(x)) / np.sqrt(np.mean(x**2))  # noqa: E731
    schroeder = crest(ex.multisine(2000, 1, FS, (1, 200), phases="schroeder").signal)
    randoms = [crest(ex.multisine(2000, 1, FS, (1, 200), seed=s).signal) for s in range(10)]
    assert schroeder < 2.0 < np.median(randoms)


def test_odd_multisine_leaves_even_lines_and_a_third_of_odd_lines_unexcited():
    e = ex.multisine(1200, 2, FS, (1, 300), odd=True, skip_fraction=1 / 3, seed=4)
    assert np.all(e.excited_lines % 2 == 1)
    odd_in_band = np.arange(1, 361, 2)
    assert 0.6 < e.excited_lines.size / odd_in_band.size < 0.72


def test_swept_sine_and_noise_keep_their_power_in_the_band():
    band = (10.0, 80.0)
    assert _band_share(ex.swept_sine(20, FS, band).signal, band) > 0.95
    assert _band_share(ex.band_limited_noise(20, FS, band, seed=2).signal, band) > 0.95


def test_rising_noise_rises_continuously():
    x = ex.rising_noise(40, FS, (5, 100), start_fraction=0.05, seed=3).signal
    rms = np.sqrt(np.mean(x.reshape(40, -1) ** 2, axis=1))  # one value per second
    assert rms[-1] > 8 * rms[0]
    # Continuous: every second's level follows the straight line from 0.05 to 1 (no steps, no plateaus).
    line = np.linspace(0.05, 1.0, 40 * 1000).reshape(40, -1).mean(axis=1)
    ratio = rms / line
    assert np.all(np.abs(ratio / np.median(ratio) - 1) < 0.3)


def test_detect_period_finds_the_repeating_parts_of_a_mixed_record():
    rng = np.random.default_rng(0)
    ms = ex.multisine(512, 6, FS, (2, 200), seed=5).signal
    x = np.concatenate([rng.standard_normal(3000), ms, rng.standard_normal(2000)])
    parts = ex.detect_period(x + 0.01 * rng.standard_normal(x.size))
    assert len(parts) == 1 and parts[0].period_samples == 512
    assert abs(parts[0].start - 3000) < 512 and parts[0].n_periods >= 5


def test_detect_period_finds_nothing_in_noise():
    assert ex.detect_period(ex.band_limited_noise(10, FS, (1, 100), seed=1).signal) == []


@settings(max_examples=25, deadline=None)
@given(period=st.integers(16, 400), periods=st.integers(3, 8), lead=st.integers(0, 500), seed=st.integers(0, 1000))
def test_detect_period_property(period, periods, lead, seed):
    rng = np.random.default_rng(seed)
    periods = max(periods, -(-300 // period))  # a part must hold 256 samples or more
    one = rng.standard_normal(period)
    x = np.concatenate([rng.standard_normal(lead), np.tile(one, periods)])
    parts = ex.detect_period(x)
    assert parts and parts[-1].period_samples == period
    assert parts[-1].n_periods >= periods - 1


def _linear_response(u: np.ndarray) -> tuple[np.ndarray, tuple]:
    b, a = scipy.signal.butter(2, 0.1)
    return scipy.signal.lfilter(b, a, u), (b, a)


def test_bla_of_a_linear_system_is_its_frf_and_shows_no_distortion():
    e = ex.multisine(1024, 8, FS, (1, 300), odd=True, skip_fraction=1 / 3, seed=2)
    rng = np.random.default_rng(1)
    y, (b, a) = _linear_response(e.signal)
    y = y + 1e-3 * rng.standard_normal(y.size)
    part = ex.detect_period(e.signal)[0]
    bla = ex.best_linear_approximation(e.signal, y, FS, part)
    _, H = scipy.signal.freqz(b, a, worN=bla.freqs_hz, fs=FS)
    z = np.abs(bla.G - H) / bla.G_std
    assert np.median(z) < 2 and np.mean(z < 4) > 0.97
    assert not bla.nonlinear()


@pytest.mark.parametrize("power, group", [(3, "odd_in_band"), (2, "even_in_band")])
def test_bla_distortion_lands_on_the_lines_of_its_order(power, group):
    e = ex.multisine(1024, 8, FS, (1, 150), odd=True, skip_fraction=1 / 3, seed=3)
    x, _ = _linear_response(e.signal)
    y = x + 0.05 * x**power + 1e-3 * np.random.default_rng(2).standard_normal(x.size)
    bla = ex.best_linear_approximation(e.signal, y, FS, ex.detect_period(e.signal)[0])
    d = bla.distortion()
    assert bla.nonlinear()
    assert d[group]["fraction_above_10x"] > 0.5
    other = "even_in_band" if group == "odd_in_band" else "odd_in_band"
    assert d[other]["fraction_above_10x"] < 0.1


def test_local_polynomial_noise_recovers_white_noise_variance():
    rng = np.random.default_rng(3)
    u = ex.band_limited_noise(20, FS, (1, 300), seed=4).signal
    y, _ = _linear_response(u)
    sigma = 0.01
    var = ex.local_polynomial_noise(u, y + sigma * rng.standard_normal(u.size))
    noise_rms = np.sqrt(2 * var[1:].sum() / u.size**2)
    assert noise_rms == pytest.approx(sigma, rel=0.1)
