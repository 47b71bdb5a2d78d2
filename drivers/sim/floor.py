"""Floor excitation: the base acceleration under the four springs, generated in blocks.

The plant integrates the floor exactly for a signal linear between samples (first-order hold,
avis.drivers.sim.model.discretize), so the samples produced here are the floor acceleration
at the sample instants. Random excitation is Gaussian white noise through a 4th-order
Butterworth band-pass (scipy.signal, second-order sections, filter state carried from block to
block so blocks join seamlessly), scaled to the requested RMS with the filter's exact power
gain.
"""
from __future__ import annotations

import numpy as np
import scipy.signal

from avis.drivers.sim.settings import FloorSettings


class FloorGenerator:
    """Floor acceleration samples [m/s^2], shape (n, 4), block by block, deterministic.

    Parameters
    ----------
    settings : FloorSettings
    rate_hz : float
        Sample rate [Hz].
    rng : numpy.random.Generator
        Source of the random floor (its own stream, so other settings do not change it).
    """

    def __init__(self, settings: FloorSettings, rate_hz: float, rng: np.random.Generator):
        self.settings = settings
        self.rate_hz = float(rate_hz)
        self._rng = rng
        self._n = 0  # samples produced so far
        s = settings
        if s.kind == "random":
            nyq = self.rate_hz / 2
            lo, hi = s.band_hz
            if hi >= nyq:
                hi = 0.9 * nyq  # keep the band below Nyquist at low sample rates
            if lo >= hi:
                raise ValueError(f"floor band {s.band_hz} Hz does not fit below Nyquist ({nyq} Hz)")
            self._sos = scipy.signal.butter(4, [lo, hi], btype="bandpass", fs=self.rate_hz, output="sos")
            # Exact output power for unit-variance white input: mean |H|^2 over the unit circle.
            _, h = scipy.signal.sosfreqz(self._sos, worN=1 << 15, whole=True)
            self._scale = s.level_m_per_s2_rms / np.sqrt(np.mean(np.abs(h) ** 2))
            n_ch = 1 if s.pattern == "common" else 4
            self._zi = np.zeros((self._sos.shape[0], 2, n_ch))

    def block(self, n: int) -> np.ndarray:
        """The next ``n`` samples, shape (n, 4)."""
        s = self.settings
        t = (self._n + np.arange(n)) / self.rate_hz
        self._n += n
        amp = s.level_m_per_s2_rms * np.sqrt(2.0)
        if s.kind == "none" or s.level_m_per_s2_rms == 0:
            out = np.zeros((n, 1))
        elif s.kind == "random":
            white = self._rng.standard_normal((n, self._zi.shape[2]))
            y, self._zi = scipy.signal.sosfilt(self._sos, white, axis=0, zi=self._zi)
            out = self._scale * y
        elif s.kind == "sine":
            out = amp * np.sin(2 * np.pi * s.frequency_hz * t)[:, None]
        else:  # sweep: logarithmic, repeating every sweep_period_s, phase continuous within a period
            f0, f1 = s.sweep_hz
            tau = np.mod(t, s.sweep_period_s)
            out = amp * scipy.signal.chirp(tau, f0, s.sweep_period_s, f1, method="logarithmic", phi=-90)[:, None]
        if out.shape[1] == 1:
            if s.kind in ("sine", "sweep") and s.pattern == "independent":
                # Independent deterministic floors: each spring a quarter period apart.
                shifts = np.arange(4) / (4 * (s.frequency_hz if s.kind == "sine" else s.sweep_hz[0]))
                cols = [out[:, 0]]
                for dt in shifts[1:]:
                    tt = t - dt
                    if s.kind == "sine":
                        cols.append(amp * np.sin(2 * np.pi * s.frequency_hz * tt))
                    else:
                        cols.append(amp * scipy.signal.chirp(np.mod(tt, s.sweep_period_s), f0, s.sweep_period_s, f1,
                                                             method="logarithmic", phi=-90))
                return np.column_stack(cols)
            return np.repeat(out, 4, axis=1)
        return out
