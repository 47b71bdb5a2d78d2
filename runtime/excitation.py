"""Excitation injection for identification: random, multisine or sine sweep on chosen actuators.

The signal is computed once, off the loop thread; the loop plays it one row per tick (no
allocation, no random numbers drawn in the hot path), adds it to the controller's command (on
top of a running controller) or to zero (open loop, passive mode), and records it as
``e1..e4``. Every kind is built so that the MIMO H1 estimate of the 4 x 4 FRF exists:

- ``random``: band-limited Gaussian noise (random complex spectrum on the band's FFT bins,
  inverse FFT), an independent realisation per actuator that spans the whole record
  (``duration_s``, up to :data:`MAX_RANDOM_SPAN_S`; ``period_s`` when the run is open-ended), so
  no Welch segment repeats another and G_uu has full rank at every line. A realisation looped
  with a period shorter than a Welch segment gives the same segment every time and G_uu of rank
  one: that is refused.
- ``multisine``: flat-amplitude multisine on every FFT line of the band, random phases drawn
  independently per actuator, in four blocks of ``periods_per_block`` whole periods. In block
  b actuator j plays h_bj s_j(t), h the 4 x 4 Hadamard matrix, so the four blocks' spectra at
  every line form the matrix diag(S) H^T, orthogonal by construction (Dobrowiecki, Schoukens &
  Guillaume 2006). The first period of each block is the transient after the sign switch; it
  is marked in the plan and left out by the estimator.
- ``sweep``: a logarithmic sine sweep f_lo -> f_hi over one period (scipy.signal.chirp),
  repeated, with the same Hadamard block signs; a periodic sweep has energy on every line of
  the band, so the same block estimator applies.

What was injected goes into the recording's sidecar as the plan (:meth:`ExcitationPlayer.plan`):
kind, lines, blocks and their signs, transient periods, levels, seed and the loop tick it
started at, which is what ``avis identify`` reads to pick the estimator.

Every start and stop fades over ``fade_s`` so the excitation itself never asks for a force step.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import scipy.linalg
from scipy import signal

from avis.plant.geometry import N_CHANNELS
from avis.runtime.excitation_kinds import BLOCK_KINDS, KINDS

N = N_CHANNELS
#: Sign of actuator j in block b (rows: blocks). Orthogonal: H H^T = 4 I.
HADAMARD = scipy.linalg.hadamard(N).astype(float)
#: The longest random realisation held in memory [s] (4 channels at 10 kHz: 96 MB); a longer
#: run repeats it, which leaves G_uu full rank because the repeat is far longer than a segment.
MAX_RANDOM_SPAN_S = 300.0
#: Independent Welch segments a random realisation must hold at the requested resolution: the
#: 4 x 4 G_uu needs at least four, and its inverse's variance falls with their number.
MIN_RANDOM_SEGMENTS = 4
#: Periods after each block switch left out as transient.
TRANSIENT_PERIODS = 1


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
        Stop by itself after this long [s]. None: a block kind plays its four blocks once when
        ``identify``, otherwise everything runs until stopped.
    period_s : float
        Period of the multisine / sweep (the line spacing is 1 / period_s); length of the random
        realisation when ``duration_s`` is None [s].
    seed : int
        Random seed (random amplitudes and phases).
    fade_s : float
        Fade-in and fade-out time [s].
    identify : bool
        The excitation is meant for the 4 x 4 MIMO FRF: refused unless it can give it
        (:meth:`identification_problems`).
    periods_per_block : int
        Whole periods per Hadamard block (block kinds); the first is the transient.
    resolution_hz : float
        Finest line spacing the identification needs [Hz]: the table's modes have half-power
        bandwidths of 0.6-0.9 Hz, so lines 0.25 Hz apart put several lines on each peak.
    saturate : bool
        Play it even when its peak exceeds the payload's force limit (a deliberate fault
        injection); by default such an excitation is refused before it starts.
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
    identify: bool = True
    periods_per_block: int = 4
    resolution_hz: float = 0.25
    saturate: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if not self.channels or len(set(self.channels)) != len(self.channels) or \
                any(c not in (1, 2, 3, 4) for c in self.channels):
            raise ValueError(f"channels must be distinct actuator numbers 1..4, got {list(self.channels)}")
        for name in ("level_N", "f_lo_hz", "f_hi_hz", "period_s", "resolution_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v}")
        if not self.f_lo_hz < self.f_hi_hz:
            raise ValueError(f"f_lo_hz ({self.f_lo_hz}) must be below f_hi_hz ({self.f_hi_hz})")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be positive or null, got {self.duration_s}")
        if not (math.isfinite(self.fade_s) and self.fade_s >= 0):
            raise ValueError(f"fade_s must be >= 0, got {self.fade_s}")
        if isinstance(self.periods_per_block, bool) or int(self.periods_per_block) != self.periods_per_block \
                or self.periods_per_block < 1:
            raise ValueError(f"periods_per_block must be a whole number >= 1, got {self.periods_per_block}")
        if self.identify:
            problems = self.identification_problems()
            if problems:
                raise ValueError("this excitation cannot identify the 4 x 4 FRF: " + "; ".join(problems)
                                 + " (or start it with identify false)")

    @property
    def plan_s(self) -> float:
        """Length of the four Hadamard blocks [s] (block kinds)."""
        return N * self.periods_per_block * self.period_s

    @property
    def random_span_s(self) -> float:
        """Length of the random realisation before it repeats [s]."""
        return min(self.duration_s if self.duration_s is not None else self.period_s, MAX_RANDOM_SPAN_S)

    def identification_problems(self) -> list[str]:
        """Why this excitation cannot give the 4 x 4 MIMO H1 estimate (empty when it can)."""
        out = []
        if sorted(self.channels) != [1, 2, 3, 4]:
            out.append(f"the MIMO H1 estimate needs all four actuators driven, got channels {list(self.channels)}")
        if self.kind in BLOCK_KINDS:
            if 1.0 / self.period_s > self.resolution_hz * (1 + 1e-9):
                out.append(f"period_s = {self.period_s:g} s gives lines {1 / self.period_s:g} Hz apart, coarser than "
                           f"the {self.resolution_hz:g} Hz the modes need; use period_s >= {1 / self.resolution_hz:g} s")
            if self.periods_per_block < TRANSIENT_PERIODS + 2:
                out.append(f"periods_per_block = {self.periods_per_block} leaves fewer than two steady periods per "
                           f"block after the {TRANSIENT_PERIODS} transient one (no noise estimate); use >= "
                           f"{TRANSIENT_PERIODS + 2}")
            if self.duration_s is not None and self.duration_s < self.plan_s:
                out.append(f"duration_s = {self.duration_s:g} s is shorter than the four blocks "
                           f"({N} x {self.periods_per_block} x {self.period_s:g} s = {self.plan_s:g} s)")
        else:
            need = MIN_RANDOM_SEGMENTS / self.resolution_hz
            if self.random_span_s < need * (1 - 1e-9):
                where = "duration_s" if self.duration_s is not None else "period_s (no duration_s given)"
                out.append(f"the random realisation repeats every {self.random_span_s:g} s ({where}); a Welch "
                           f"estimate with {self.resolution_hz:g} Hz lines needs {need:g} s that do not repeat "
                           f"({MIN_RANDOM_SEGMENTS} segments of {1 / self.resolution_hz:g} s), or every segment is "
                           f"the same and G_uu has rank one; give duration_s >= {need:g}")
        return out

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d


@dataclass(frozen=True)
class ExcitationSignal:
    """A built excitation: one period of the base signal and the block signs.

    Attributes
    ----------
    base : ndarray, shape (n, 4)
        One period [N] (the whole realisation for ``random``); unused channels are zero.
    signs : ndarray, shape (n_blocks, 4)
        Sign of each actuator per block (one row of ones for ``random``).
    periods_per_block : int
        Periods of ``base`` per block (0: no blocks).
    lines_hz : ndarray
        Frequencies carrying excitation [Hz] (the band's FFT lines of one period).
    """

    base: np.ndarray
    signs: np.ndarray
    periods_per_block: int
    lines_hz: np.ndarray


def _band_bins(spec: ExcitationSpec, n: int, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    freqs = np.fft.rfftfreq(n, 1.0 / rate_hz)
    band = np.flatnonzero((freqs >= spec.f_lo_hz) & (freqs <= spec.f_hi_hz))
    return freqs, band


def build_excitation(spec: ExcitationSpec, rate_hz: float) -> ExcitationSignal:
    """The excitation for a loop at ``rate_hz``.

    Raises
    ------
    ValueError
        When the band does not fit below the Nyquist frequency or holds too few lines.
    """
    nyq = rate_hz / 2
    if spec.f_hi_hz >= nyq:
        raise ValueError(f"f_hi_hz = {spec.f_hi_hz} Hz must be below the Nyquist frequency {nyq:g} Hz")
    blocks = spec.kind in BLOCK_KINDS
    length_s = spec.period_s if blocks else spec.random_span_s
    n = max(2, int(round(length_s * rate_hz)))
    out = np.zeros((n, N))
    chans = [c - 1 for c in spec.channels]
    rng = np.random.default_rng(spec.seed)
    freqs, band = _band_bins(spec, n, rate_hz)
    if band.size < len(chans):
        raise ValueError(f"the band {spec.f_lo_hz}-{spec.f_hi_hz} Hz holds {band.size} frequency lines of "
                         f"{rate_hz / n:g} Hz; widen it or lengthen period_s")
    if spec.kind == "sweep":
        t = np.arange(n) / rate_hz
        # The chirp covers one period exactly, so the repeated sweep is periodic in n samples.
        s = spec.level_N * signal.chirp(t, spec.f_lo_hz, n / rate_hz, spec.f_hi_hz, method="logarithmic", phi=-90)
        out[:, chans] = s[:, None]
    else:
        for c in chans:
            spec_c = np.zeros(freqs.size, dtype=complex)
            if spec.kind == "multisine":
                spec_c[band] = np.exp(2j * np.pi * rng.random(band.size))
            else:
                spec_c[band] = rng.standard_normal(band.size) + 1j * rng.standard_normal(band.size)
            x = np.fft.irfft(spec_c, n)
            out[:, c] = x * (spec.level_N / np.sqrt(np.mean(x * x)))
    if blocks:
        signs = np.zeros((N, N))
        signs[:, chans] = HADAMARD[:, : len(chans)]
        ppb = spec.periods_per_block
    else:
        signs = np.zeros((1, N))
        signs[0, chans] = 1.0
        ppb = 0
    return ExcitationSignal(out, signs, ppb, freqs[band])


def build_signal(spec: ExcitationSpec, rate_hz: float) -> np.ndarray:
    """One period of the excitation (the whole realisation for ``random``), shape (n, 4) [N]."""
    return build_excitation(spec, rate_hz).base


class ExcitationPlayer:
    """Plays an excitation one tick at a time, with fades at start and stop.

    Parameters
    ----------
    spec : ExcitationSpec
    rate_hz : float
        Loop rate [Hz].
    """

    def __init__(self, spec: ExcitationSpec, rate_hz: float) -> None:
        self.spec = spec
        self.rate_hz = float(rate_hz)
        sig = build_excitation(spec, rate_hz)
        self.signal = sig
        self.buffer = sig.base
        self._signs = sig.signs
        self._period_n = sig.base.shape[0]
        self._ppb = sig.periods_per_block
        # Computed here, off the loop thread: plan() runs on it at every segment change.
        self._levels = [float(v) for v in np.sqrt(np.mean(sig.base ** 2, axis=0))]
        #: Largest force the signal commands on any channel [N] (the Hadamard signs are +-1).
        self.peak_N = float(np.max(np.abs(sig.base))) if sig.base.size else 0.0
        self.out = np.zeros(N)
        self._i = 0
        self._period = 0
        self._block = 0
        self._k = 0
        self._fade = max(1, int(round(spec.fade_s * rate_hz)))
        if spec.duration_s is not None:
            stop = int(round(spec.duration_s * rate_hz))
        elif spec.kind in BLOCK_KINDS and spec.identify:
            # One pass of the four blocks; the fade-out comes after the last steady period.
            stop = N * self._ppb * self._period_n + self._fade
        else:
            stop = None
        self._stop_at = None if stop is None else max(self._fade, stop)
        self._fading_out_from: int | None = None
        self.start_tick: int | None = None
        self.done = False

    @property
    def columns(self) -> list[str]:
        return [f"e{c}" for c in self.spec.channels]

    def plan(self) -> dict:
        """What is injected, for the recording's sidecar (plain types; ``start_tick`` is the loop
        tick of the first sample, row ``start_tick - segment start_tick`` of the segment)."""
        s, sig = self.spec, self.signal
        lines = sig.lines_hz
        d = {
            "kind": s.kind, "channels": list(s.channels), "level_N": s.level_N, "seed": s.seed,
            "band_hz": [s.f_lo_hz, s.f_hi_hz], "rate_hz": self.rate_hz, "start_tick": self.start_tick,
            "fade_samples": self._fade, "identify": s.identify,
            "levels_rms_N": self._levels,
            "lines": {"first_hz": float(lines[0]), "last_hz": float(lines[-1]), "count": int(lines.size),
                      "spacing_hz": self.rate_hz / self._period_n},
        }
        if s.kind in BLOCK_KINDS:
            d.update(period_samples=self._period_n, periods_per_block=self._ppb, transient_periods=TRANSIENT_PERIODS,
                     blocks=int(self._signs.shape[0]), block_signs=self._signs.astype(int).tolist(),
                     block_samples=self._ppb * self._period_n)
        else:
            d.update(span_samples=self._period_n, repeats=self._stop_at is None or self._stop_at > self._period_n)
        d["duration_samples"] = self._stop_at
        return d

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
        np.multiply(self.buffer[self._i], self._signs[self._block], out=self.out)
        if gain < 1.0:
            self.out *= gain
        self._i += 1
        if self._i >= self._period_n:
            self._i = 0
            if self._ppb:
                self._period += 1
                if self._period % self._ppb == 0:
                    self._block = (self._block + 1) % self._signs.shape[0]
        self._k = k + 1
        return self.out
