"""Low-frequency accelerometer errors of the simulated sensors: offset, drift and 1/f noise.

A real accelerometer (piezo-electric with its charge amplifier, or MEMS) reads an offset, drifts
(temperature: a slow ramp; the bias wandering: a random walk) and has flicker (1/f) noise that
rises above the white floor below its corner. The white noise of the payload's ``sensors``
section is all the simulator had; a slow integrator leak (0.02 Hz) is only tested against what a
real sensor does with these. They are a sensor property, not left-out physics of the table, so
they live here as a simulator setting (``simulation.sensor_lowfreq``), off by default.

1/f noise: the sum of first-order low-passed white noises with corners two per decade from
``flicker_low_hz`` to Nyquist/4, each weighted by its corner (sum_k c_k^2 w_k / (w^2 + w_k^2)
is ~1/f between the extreme corners, +-0.4 dB), scaled to the given amplitude spectral density
at 1 Hz. Filters carry their state from block to block; every sensor gets its own realization.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal

from avis.plant.effects import _finite

#: Readings the errors apply to: y1..y4 then b1..b4.
N_READINGS = 8


def _eight(value: float | tuple[float, ...] | list[float], what: str) -> tuple[float, ...]:
    vals = (float(value),) * N_READINGS if isinstance(value, (int, float)) else tuple(float(v) for v in value)
    if len(vals) != N_READINGS:
        raise ValueError(f"{what}: give one value or eight (y1..y4, b1..b4), got {len(vals)}")
    for v in vals:
        _finite(v, what)
    return vals


@dataclass(frozen=True)
class SensorLowFrequency:
    """Offset, drift and 1/f noise of the eight simulated accelerometers (y1..y4, b1..b4).

    Attributes
    ----------
    offset_m_per_s2 : float or 8 floats
        Constant offset of each reading [m/s^2].
    drift_m_per_s2_per_s : float or 8 floats
        Slow ramp of each reading's offset [m/s^2 per s].
    random_walk_m_per_s2_per_sqrt_s : float
        Bias random walk: the offset's rms change grows as this times sqrt(t) [m/s^2 / sqrt(s)].
    flicker_m_per_s2_per_sqrt_hz : float
        Amplitude spectral density of the 1/f noise at 1 Hz [m/s^2 / sqrt(Hz)] (one-sided).
    flicker_low_hz : float
        Lowest corner of the 1/f approximation [Hz] (below it the noise is white again).
    """

    offset_m_per_s2: tuple[float, ...] | float = 0.0
    drift_m_per_s2_per_s: tuple[float, ...] | float = 0.0
    random_walk_m_per_s2_per_sqrt_s: float = 0.0
    flicker_m_per_s2_per_sqrt_hz: float = 0.0
    flicker_low_hz: float = 1.0e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, "offset_m_per_s2", _eight(self.offset_m_per_s2, "sensor_lowfreq.offset_m_per_s2"))
        object.__setattr__(self, "drift_m_per_s2_per_s",
                           _eight(self.drift_m_per_s2_per_s, "sensor_lowfreq.drift_m_per_s2_per_s"))
        for key in ("random_walk_m_per_s2_per_sqrt_s", "flicker_m_per_s2_per_sqrt_hz"):
            if _finite(getattr(self, key), f"sensor_lowfreq.{key}") < 0:
                raise ValueError(f"sensor_lowfreq.{key} must be >= 0, got {getattr(self, key)!r}")
        if not _finite(self.flicker_low_hz, "sensor_lowfreq.flicker_low_hz") > 0:
            raise ValueError(f"sensor_lowfreq.flicker_low_hz must be > 0, got {self.flicker_low_hz!r}")

    @property
    def enabled(self) -> bool:
        return (any(self.offset_m_per_s2) or any(self.drift_m_per_s2_per_s)  # type: ignore[arg-type]
                or self.random_walk_m_per_s2_per_sqrt_s > 0 or self.flicker_m_per_s2_per_sqrt_hz > 0)


class LowFrequencyErrors:
    """The errors as samples, block by block, shape (n, 8), deterministic for its generator."""

    def __init__(self, settings: SensorLowFrequency, rate_hz: float, rng: np.random.Generator) -> None:
        self.settings = s = settings
        self.rate_hz = float(rate_hz)
        self._rng = rng
        T = 1.0 / self.rate_hz
        self._n = 0
        self._walk = np.zeros(N_READINGS)
        self._offset = np.asarray(s.offset_m_per_s2, dtype=float)
        self._drift = np.asarray(s.drift_m_per_s2_per_s, dtype=float)
        # 1/f bank: one-pole low-passes y[n] = a y[n-1] + (1 - a) x[n], corners two per decade.
        hi = self.rate_hz / 4
        n_poles = max(1, int(math.ceil(2 * math.log10(hi / s.flicker_low_hz))) + 1)
        corners = np.logspace(math.log10(s.flicker_low_hz), math.log10(hi), n_poles)
        self._a = np.exp(-2 * np.pi * corners * T)
        # White input of unit variance per sample through pole k has the one-sided density
        # 2 T (1 - a)^2 / |1 - a e^-jwT|^2 ~ 2 T w_k^2 / (w^2 + w_k^2); with weights g_k^2 = 1/w_k
        # the sum over log-spaced corners is ~1/w between the extreme ones. Scaled to the density
        # asked for at 1 Hz (computed, not approximated).
        g = 1.0 / np.sqrt(2 * np.pi * corners)
        w1 = 2 * np.pi * 1.0
        dens = np.sum(g**2 * 2 * T * (1 - self._a) ** 2 / np.abs(1 - self._a * np.exp(-1j * w1 * T)) ** 2)
        self._g = g * (s.flicker_m_per_s2_per_sqrt_hz / math.sqrt(dens) if dens > 0 else 0.0)
        self._zi = np.zeros((n_poles, N_READINGS))
        self._flicker = s.flicker_m_per_s2_per_sqrt_hz > 0
        self._rw = s.random_walk_m_per_s2_per_sqrt_s * math.sqrt(T)

    def block(self, n: int) -> np.ndarray:
        """The next ``n`` samples of the summed errors [m/s^2], shape (n, 8)."""
        t = (self._n + np.arange(n)) / self.rate_hz
        self._n += n
        out = self._offset + t[:, None] * self._drift
        if self._rw > 0:
            steps = self._rw * self._rng.standard_normal((n, N_READINGS))
            walk = self._walk + np.cumsum(steps, axis=0)
            self._walk = walk[-1].copy()
            out = out + walk
        if self._flicker:
            white = self._rng.standard_normal((len(self._a), n, N_READINGS))
            for k, a in enumerate(self._a):
                y, _ = scipy.signal.lfilter([1 - a], [1, -a], white[k], axis=0, zi=self._zi[k][None, :] * a)
                self._zi[k] = y[-1]
                out = out + self._g[k] * y
        return out
