"""The force a controller spends on accelerometer noise at low frequency (avis.controllers.noise_force)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.config import load_payload
from avis.controllers.loop_shaping import design_loop_shaping
from avis.controllers.noise_force import SensorNoise, force_per_sensor_noise, noise_force_rms, sensor_noise_from_config
from avis.controllers.objectives import LoopEvaluator, Targets
from avis.controllers.sampled import _freq_response, sensor_noise_force_rms
from avis.controllers.spec import specs_from_config

RATE = 2000.0


@pytest.fixture(scope="module")
def cfg():
    return load_payload(None)


def _design(cfg, **changes):
    spec = dataclasses.replace(specs_from_config(cfg, RATE).loop_shaping, **changes)
    return design_loop_shaping(cfg.table, spec, RATE)


def _objectives(cfg, d, noise: SensorNoise):
    ev = LoopEvaluator(cfg.table, RATE, 20.0, noise.white_m_per_s2_rms, sensor_noise=noise)
    return ev.evaluate(d.A, d.B, d.C, d.D, robust=False)


def test_the_force_is_linear_in_the_noise_amplitude(cfg):
    """Twice the noise (every term) gives twice the rms force, in the low band and overall."""
    d = _design(cfg)
    one = _objectives(cfg, d, SensorNoise())
    two = _objectives(cfg, d, SensorNoise().scaled(2.0))
    assert one.noise_force_lowfreq_N_rms > 0.1  # the tuned 0.02 Hz leak: ~0.5 N from the random walk
    assert two.noise_force_lowfreq_N_rms == pytest.approx(2 * one.noise_force_lowfreq_N_rms, rel=1e-9)
    assert two.noise_force_total_N_rms == pytest.approx(2 * one.noise_force_total_N_rms, rel=1e-9)
    assert one.noise_force_total_N_rms >= one.noise_force_lowfreq_N_rms


def test_a_larger_leak_corner_spends_less_force_on_low_frequency_noise(cfg):
    """Loop shaping's K ~ -c s / w_l^2 below the leak: the random walk's force density
    c^2 |K|^2 2 sigma^2 / w^2 is ~ (c / w_l^2)^2 flat down to DC, so a leak 2.5x higher cuts the
    low-band force by several times."""
    slow = _objectives(cfg, _design(cfg, leak_hz=0.02), SensorNoise())
    fast = _objectives(cfg, _design(cfg, leak_hz=0.05), SensorNoise())
    assert fast.noise_force_lowfreq_N_rms < 0.5 * slow.noise_force_lowfreq_N_rms


def test_white_noise_alone_matches_the_lyapunov_figure(cfg):
    """The spectral integral of white noise over 0.01 Hz-Nyquist is the stationary covariance of
    the sampled loop (discrete Lyapunov equation) to within the log grid's accuracy."""
    d = _design(cfg)
    ev = LoopEvaluator(cfg.table, RATE, 20.0, 1e-4)
    Kz = _freq_response(d.A, d.B, d.C, d.D, ev.zf)
    _, _, M = ev.responses(Kz)
    V = force_per_sensor_noise(Kz, M)
    f = ev.freqs_hz
    spectral = noise_force_rms(V, f, SensorNoise(1e-4, 0.0, 0.0).psd(f, RATE), (f[0], f[-1]))
    exact = sensor_noise_force_rms(ev.plant, d.A, d.B, d.C, d.D, 1e-4)
    np.testing.assert_allclose(spectral, exact, rtol=0.05)


def test_random_walk_dominates_the_low_band_and_the_budget_is_a_target(cfg):
    d = _design(cfg)
    walk = _objectives(cfg, d, SensorNoise(1e-12, 0.0, 1e-4)).noise_force_lowfreq_N_rms
    flick = _objectives(cfg, d, SensorNoise(1e-12, 1e-5, 0.0)).noise_force_lowfreq_N_rms
    assert walk > 10 * flick
    o = _objectives(cfg, d, SensorNoise(1e-4, 1e-5, 1e-3))  # a poor sensor: 10x the random walk
    assert not o.checks(Targets())["low-frequency noise force"]
    assert o.checks(dataclasses.replace(Targets(), lowfreq_noise_force_fraction=1.0))["low-frequency noise force"]


def test_payload_sensor_section_gives_the_noise(cfg):
    n = sensor_noise_from_config(cfg.section("sensors"))
    assert n == SensorNoise(1e-4, 1e-5, 1e-4)


@settings(max_examples=40, deadline=None)
@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=3), st.none()))
def test_bad_noise_terms_are_refused_naming_the_key(v):
    ok = isinstance(v, float) and np.isfinite(v) and v >= 0
    if ok:
        assert SensorNoise(random_walk_m_per_s2_per_sqrt_s=v).random_walk_m_per_s2_per_sqrt_s == v
    else:
        with pytest.raises(ValueError, match="sensors.random_walk_m_per_s2_per_sqrt_s"):
            SensorNoise(random_walk_m_per_s2_per_sqrt_s=v)  # type: ignore[arg-type]
