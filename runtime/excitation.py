"""Excitation injection for identification: random, multisine or sine sweep on chosen actuators.

The signal is computed once, off the loop thread, into a buffer of shape (n, 4) [N]; the loop
plays it one row per tick (no allocation, no random numbers drawn in the hot path), adds it to
the controller's command (on top of a running controller) or to zero (open loop, passive
mode), and records it as ``e1..e4``.

- ``random``: periodic band-limited Gaussian noise (random complex spectrum on the band's FFT
  bins, inverse FFT), independent per channel, rms ``level_N``. Periodic, so looping the buffer
  leaves no seam and an FRF estimate over whole periods has no leakage.
- ``multisine``: flat-spectrum multisine over the band, 1 Hz resolution by default, random
  phases; with several channels the bins are interleaved (channel i gets every n-th bin) so the
  channels are uncorrelated and a MIMO FRF can be separated. rms ``level_N`` per channel.
- ``sweep``: logarithmic sine sweep f_lo -> f_hi (scipy.signal.chirp), amplitude ``level_N``,
  the same on every chosen channel.

Every start and stop fades over ``fade_s`` so the excitation itself never asks for a force step.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from avis.plant.geometry import N_CHANNELS
from scipy import signal

KINDS = ("random", "multisine", "sweep")


@dataclass(frozen=True)
class ExcitationSpec:
    """What to inject.

    Attributes
    ----------
    kind : str
        ``random``, ``multisine`` or ``sweep``.
    channels : tuple of int
        Actuators 1..4 that are driven.
    level_N : float
        rms per channel (random, multisine) or amplitude (sweep) [N].
    f_lo_hz, f_hi_hz : float
        Band [Hz].
    duration_s : float or None
        Stop by itself after this long [s]; None runs until stopped (a sweep then repeats).
    period_s : float
        Period of random / multisine signals, sweep length when ``duration_s`` is None [s].
    seed : int
        Random seed (random amplitudes and phases).
    fade_s : float
        Fade-in and fade-out time [s].
    """

    kind: str = "random"
    channels: tuple[int, ...] = (1, 2, 3, 4)
    level_N: float = 1.0
    f_lo_hz: float = 2.0
    f_hi_hz: float = 200.0
    duration_s: float | None = None
    period_s: float = 4.0
    seed: int = 0
    fade_s: float = 0.02

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if not self.channels or len(set(self.channels)) != len(self.channels) or \
                any(c not in (1, 2, 3, 4) for c in self.channels):
            raise ValueError(f"channels must be distinct actuator numbers 1..4, got {list(self.channels)}")
        for name in ("level_N", "f_lo_hz", "f_hi_hz", "period_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v}")
        if not self.f_lo_hz < self.f_hi_hz:
            raise ValueError(f"f_lo_hz ({self.f_lo_hz}) must be below f_hi_hz ({self.f_hi_hz})")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be positive or null, got {self.duration_s}")
        if not (math.isfinite(self.fade_s) and self.fade_s >= 0):
            raise ValueError(f"fade_s must be >= 0, got {self.fade_s}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d


def build_signal(spec: ExcitationSpec, rate_hz: float) -> np.ndarray:
    """The excitation buffer, shape (n, 4) [N]; unused channels are zero.

    Raises
    ------
    ValueError
        When the band does not fit below the Nyquist frequency or holds no frequency bin.
    """
    nyq = rate_hz / 2
    if spec.f_hi_hz >= nyq:
        raise ValueError(f"f_hi_hz = {spec.f_hi_hz} Hz must be below the Nyquist frequency {nyq:g} Hz")
    length_s = spec.period_s if spec.kind != "sweep" or spec.duration_s is None else spec.duration_s
    n = max(2, int(round(length_s * rate_hz)))
    out = np.zeros((n, N_CHANNELS))
    chans = [c - 1 for c in spec.channels]
    rng = np.random.default_rng(spec.seed)
    if spec.kind == "sweep":
        t = np.arange(n) / rate_hz
        s = spec.level_N * signal.chirp(t, spec.f_lo_hz, t[-1], spec.f_hi_hz, method="logarithmic", phi=-90)
        out[:, chans] = s[:, None]
        return out
    freqs = np.fft.rfftfreq(n, 1.0 / rate_hz)
    band = np.flatnonzero((freqs >= spec.f_lo_hz) & (freqs <= spec.f_hi_hz))
    if band.size < len(chans):
        raise ValueError(f"the band {spec.f_lo_hz}-{spec.f_hi_hz} Hz holds {band.size} frequency bins of "
                         f"{1 / length_s:g} Hz; widen it or lengthen period_s")
    for i, c in enumerate(chans):
        spec_c = np.zeros(freqs.size, dtype=complex)
        if spec.kind == "multisine":
            bins = band[i::len(chans)]
            spec_c[bins] = np.exp(2j * np.pi * rng.random(bins.size))
        else:
            spec_c[band] = rng.standard_normal(band.size) + 1j * rng.standard_normal(band.size)
        x = np.fft.irfft(spec_c, n)
        out[:, c] = x * (spec.level_N / np.sqrt(np.mean(x * x)))
    return out


class ExcitationPlayer:
    """Plays an excitation buffer one tick at a time, with fades at start and stop.

    Parameters
    ----------
    spec : ExcitationSpec
    rate_hz : float
        Loop rate [Hz].
    """

    def __init__(self, spec: ExcitationSpec, rate_hz: float) -> None:
        self.spec = spec
        self.buffer = build_signal(spec, rate_hz)
        self.out = np.zeros(N_CHANNELS)
        self._i = 0
        self._k = 0
        self._fade = max(1, int(round(spec.fade_s * rate_hz)))
        self._stop_at = None if spec.duration_s is None else max(self._fade, int(round(spec.duration_s * rate_hz)))
        self._fading_out_from: int | None = None
        self.done = False

    @property
    def columns(self) -> list[str]:
        return [f"e{c}" for c in self.spec.channels]

    def stop(self) -> None:
        """Fade out from the next tick on; :attr:`done` becomes True when it reaches zero."""
        if self._fading_out_from is None:
            self._fading_out_from = self._k

    def next(self) -> np.ndarray:
        """This tick's excitation [N], shape (4,) (the same array every tick)."""
        if self.done:
            self.out[:] = 0.0
            return self.out
        k = self._k
        if self._stop_at is not None and k >= self._stop_at - self._fade and self._fading_out_from is None:
            self._fading_out_from = k
        gain = min(1.0, (k + 1) / self._fade)
        if self._fading_out_from is not None:
            gain = min(gain, 1.0 - (k - self._fading_out_from + 1) / self._fade)
            if gain <= 0.0:
                self.done = True
                self.out[:] = 0.0
                return self.out
        np.multiply(self.buffer[self._i], gain, out=self.out)
        self._i += 1
        if self._i >= self.buffer.shape[0]:
            self._i = 0
        self._k = k + 1
        return self.out
