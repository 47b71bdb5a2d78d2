"""The actuator force a controller spends on its accelerometers' noise, down to low frequency.

The white part (per-sample rms, the ADC and amplifier floor) is what
:func:`avis.controllers.sampled.sensor_noise_force_rms` takes exactly (discrete Lyapunov
equation). A real accelerometer adds, below ~10 Hz, 1/f (flicker) noise and a bias random walk
(hil_tests/test_sensor_lowfreq.py): a slow leak in the controller turns those into slow force
that the actuators pass and heat on, and that the force limit must leave room for. One-sided
power spectral densities of one reading [(m/s^2)^2 / Hz]:

    white        2 sigma_w^2 / f_s         (sigma_w rms per sample, flat up to Nyquist)
    flicker      a^2 / f                   (a: the amplitude density at 1 Hz)
    random walk  2 sigma_rw^2 / (2 pi f)^2 (rms change sigma_rw sqrt(t))

The force per sensor noise on the sampled loop is V = (I - M)^-1 K(e^{jwT}) with M the loop
broken at the plant input (y = n + P z^-1 v, v = K y; the one-sample delay does not change the
magnitude), and with the four sensors' noises independent and alike the force variance of
actuator i over a band is the integral of sum_j |V_ij|^2 S(f) over it (trapezoid on the
evaluator's log grid, which starts at 0.01 Hz: what lies below is not counted, and says so in
the band it is reported for).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class SensorNoise:
    """Noise of each plate accelerometer (module docstring).

    Attributes
    ----------
    white_m_per_s2_rms : float
        Broadband noise per sample [m/s^2 rms].
    flicker_m_per_s2_per_sqrt_hz : float
        1/f noise amplitude density at 1 Hz [m/s^2 / sqrt(Hz)].
    random_walk_m_per_s2_per_sqrt_s : float
        Bias random walk: rms change of the offset after t seconds / sqrt(t) [m/s^2 / sqrt(s)].
    """

    white_m_per_s2_rms: float = 1.0e-4
    flicker_m_per_s2_per_sqrt_hz: float = 1.0e-5
    random_walk_m_per_s2_per_sqrt_s: float = 1.0e-4

    def __post_init__(self) -> None:
        for key in ("white_m_per_s2_rms", "flicker_m_per_s2_per_sqrt_hz", "random_walk_m_per_s2_per_sqrt_s"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"sensors.{key} must be a finite number >= 0, got {v!r}")

    def psd(self, freqs_hz: np.ndarray, rate_hz: float) -> np.ndarray:
        """One-sided PSD of one reading at ``freqs_hz`` (> 0) [(m/s^2)^2 / Hz]."""
        f = np.asarray(freqs_hz, dtype=float)
        return (2 * self.white_m_per_s2_rms**2 / rate_hz + self.flicker_m_per_s2_per_sqrt_hz**2 / f
                + 2 * self.random_walk_m_per_s2_per_sqrt_s**2 / (2 * np.pi * f) ** 2)

    def scaled(self, factor: float) -> SensorNoise:
        """Every term's amplitude times ``factor``."""
        return SensorNoise(self.white_m_per_s2_rms * factor, self.flicker_m_per_s2_per_sqrt_hz * factor,
                           self.random_walk_m_per_s2_per_sqrt_s * factor)


def sensor_noise_from_config(sensors: Mapping[str, Any]) -> SensorNoise:
    """The payload's ``sensors`` section (validated, defaults filled) as a :class:`SensorNoise`."""
    return SensorNoise(float(sensors["noise_m_per_s2_rms"]),
                       float(sensors.get("flicker_m_per_s2_per_sqrt_hz", SensorNoise.flicker_m_per_s2_per_sqrt_hz)),
                       float(sensors.get("random_walk_m_per_s2_per_sqrt_s",
                                         SensorNoise.random_walk_m_per_s2_per_sqrt_s)))


def force_per_sensor_noise(Kz: np.ndarray, M: np.ndarray) -> np.ndarray:
    """V = (I - M)^-1 K, shape (nf, 4, 4): force [N] per sensor noise [m/s^2] on the closed loop."""
    return np.linalg.solve(np.eye(Kz.shape[-1]) - M, Kz)


def noise_force_rms(V: np.ndarray, freqs_hz: np.ndarray, psd: np.ndarray, band_hz: tuple[float, float]) -> np.ndarray:
    """RMS force per actuator [N] over ``band_hz`` for independent, alike noise of PSD ``psd``."""
    f = np.asarray(freqs_hz, dtype=float)
    sel = (f >= band_hz[0]) & (f <= band_hz[1])
    if sel.sum() < 2:
        raise ValueError(f"band {band_hz} Hz holds fewer than two grid frequencies")
    power = (np.abs(V[sel]) ** 2).sum(axis=2) * psd[sel][:, None]
    return np.sqrt(np.trapezoid(power, f[sel], axis=0))
