"""Welch cross-spectral matrices accumulated segment by segment, in memory that does not grow
with the record.

Every spectrum the FRF estimator needs (G_uu, G_yu, G_yy, and with references G_ur, G_yr,
G_rr) is a block of one Hermitian matrix S(f) = E[s s^H] of the stacked channels s = [r; u; y]
(Bendat & Piersol ch. 7): accumulate it once, over Welch segments as they arrive, and read
the blocks off. The numbers are those of :func:`scipy.signal.csd` (same window, ``constant``
detrending per segment, density scaling, one-sided doubling, mean over segments: the tests
compare them), but nothing of size (channel pairs x samples) is ever built, and a recording
can be fed block by block straight from disk (:func:`avis.recording.iter_chunks`).

Convention: ``S[f, a, b] = E[X_a(f) conj(X_b(f))]``, which is scipy's ``csd(x_b, x_a)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

import numpy as np
import scipy.signal

from avis.errors import InputError

#: Samples (segments x channels x segment length) transformed at once: bounds the working set
#: to ~32 MB of float64 whatever the record's length.
_BATCH_SAMPLES = 1 << 22


@dataclass(frozen=True)
class CrossSpectra:
    """An averaged one-sided cross-spectral matrix.

    Attributes
    ----------
    freqs_hz : ndarray, shape (nf,)
    S : ndarray, complex, shape (nf, nch, nch)
        ``S[f, a, b] = E[X_a conj(X_b)]`` [unit_a unit_b / Hz].
    n_segments : int
        Welch segments averaged.
    n_samples : int
        Samples fed (including a tail shorter than a segment that no segment used).
    nperseg, noverlap : int
    window : str
    """

    freqs_hz: np.ndarray
    S: np.ndarray = field(repr=False)
    n_segments: int
    n_samples: int
    nperseg: int
    noverlap: int
    window: str

    def block(self, rows: slice | np.ndarray, cols: slice | np.ndarray) -> np.ndarray:
        """``S[:, rows, cols]``: e.g. G_yu with rows the outputs and cols the inputs."""
        return self.S[:, rows, :][:, :, cols]

    def auto(self, rows: slice | np.ndarray) -> np.ndarray:
        """Auto spectra (real) of the channels ``rows``, shape (nf, n)."""
        return np.real(np.einsum("fii->fi", self.S))[:, rows]


class SpectraOverflow(InputError):
    """Samples so large that their spectra overflow float64: the recording holds no measurement there."""


class CrossSpectraAccumulator:
    """Feed blocks of samples; get the Welch cross-spectral matrix of everything fed.

    Parameters
    ----------
    n_channels : int
    sample_rate_hz : float
    nperseg : int
        Segment length [samples].
    noverlap : int
        Overlap between segments [samples], < nperseg.
    window : str
        A :func:`scipy.signal.get_window` name (periodic, as scipy's Welch uses).
    detrend : ``"constant"``, ``"linear"`` or False
        Per-segment detrending, as scipy's.
    """

    def __init__(self, n_channels: int, sample_rate_hz: float, nperseg: int, noverlap: int,
                 window: str = "hann", detrend: str | bool = "constant"):
        if nperseg < 2 or not 0 <= noverlap < nperseg:
            raise ValueError(f"need nperseg >= 2 and 0 <= noverlap < nperseg, got {nperseg}, {noverlap}")
        if detrend not in ("constant", "linear", False):
            raise ValueError(f"detrend must be 'constant', 'linear' or False, got {detrend!r}")
        self.n_channels, self.fs = int(n_channels), float(sample_rate_hz)
        self.nperseg, self.noverlap, self.window, self.detrend = int(nperseg), int(noverlap), window, detrend
        self._step = self.nperseg - self.noverlap
        self._win = scipy.signal.get_window(window, self.nperseg)
        self._scale = 1.0 / (self.fs * float(np.dot(self._win, self._win)))
        self._sum = np.zeros((self.nperseg // 2 + 1, self.n_channels, self.n_channels), complex)
        self._tail = np.empty((0, self.n_channels))
        self.n_segments = 0
        self.n_samples = 0

    def add(self, block: np.ndarray) -> None:
        """Append samples, shape (m, n_channels)."""
        block = np.asarray(block, float)
        if block.ndim != 2 or block.shape[1] != self.n_channels:
            raise ValueError(f"blocks must have shape (m, {self.n_channels}), got {block.shape}")
        self.n_samples += block.shape[0]
        buf = np.concatenate([self._tail, block]) if self._tail.size else block
        if buf.shape[0] < self.nperseg:
            self._tail = buf.copy()
            return
        n_seg = (buf.shape[0] - self.nperseg) // self._step + 1
        per_batch = max(1, _BATCH_SAMPLES // (self.n_channels * self.nperseg))
        # (n_seg, n_channels, nperseg) views, no copy, segment k starting at k * step.
        views = np.lib.stride_tricks.sliding_window_view(buf, self.nperseg, axis=0)[::self._step][:n_seg]
        for k in range(0, n_seg, per_batch):
            seg = views[k:k + per_batch]
            if self.detrend:
                seg = scipy.signal.detrend(seg, axis=-1, type=self.detrend)
            X = np.fft.rfft(seg * self._win, axis=-1)
            with np.errstate(over="ignore", invalid="ignore"):  # an absurd sample: refused in result()
                self._sum += np.einsum("saf,sbf->fab", X, X.conj())
        self.n_segments += n_seg
        self._tail = buf[n_seg * self._step:].copy()

    def result(self) -> CrossSpectra:
        """The average over the segments fed so far."""
        if self.n_segments == 0:
            raise ValueError(f"{self.n_samples} samples are fewer than one segment of {self.nperseg}")
        with np.errstate(over="ignore", invalid="ignore"):
            S = self._sum * (self._scale / self.n_segments)
        if not np.isfinite(S).all():
            bad = [i + 1 for i in range(S.shape[1]) if not np.isfinite(S[:, i, i]).all()]
            raise SpectraOverflow(f"the spectra of signal(s) {', '.join(map(str, bad))} of {S.shape[1]} (the inputs, "
                                  "then the outputs) are not finite: a sample too large to square (about 1e154 or "
                                  "more) is no measurement")
        # One-sided: every line but DC (and Nyquist for an even segment) carries both halves.
        last = -1 if self.nperseg % 2 == 0 else None
        S[1:last] *= 2.0
        f = np.fft.rfftfreq(self.nperseg, 1.0 / self.fs)
        return CrossSpectra(freqs_hz=f, S=S, n_segments=self.n_segments, n_samples=self.n_samples,
                            nperseg=self.nperseg, noverlap=self.noverlap, window=self.window)


def cross_spectra(blocks: Iterable[np.ndarray], n_channels: int, sample_rate_hz: float, nperseg: int,
                  noverlap: int, window: str = "hann", detrend: str | bool = "constant") -> CrossSpectra:
    """Accumulate :class:`CrossSpectra` over an iterable of sample blocks (m_i, n_channels)."""
    acc = CrossSpectraAccumulator(n_channels, sample_rate_hz, nperseg, noverlap, window, detrend)
    for block in blocks:
        acc.add(block)
    return acc.result()


def leakage_kernel(nperseg: int, sample_rate_hz: float, window: str = "hann", oversample: int = 2,
                   half_width_lines: float = 2) -> tuple[np.ndarray, np.ndarray]:
    """The window's spectral kernel: what a Welch estimate does to a sharp resonance.

    For an input with a flat spectrum across a few lines, the expected cross spectrum at line f
    is sum_k K_k G_yu(f + nu_k): the FRF convolved with the window's power spectrum |W(nu)|^2
    (Bendat & Piersol 8.5, resolution bias). A lightly damped mode, whose half-power width is a
    few lines, is measured broader and lower than it is; comparing the model convolved with the
    same kernel removes that bias from the fit (mostly a too-high damping otherwise).

    Returns
    -------
    offsets_hz : ndarray, shape (2 oversample half_width_lines + 1,)
    weights : ndarray, same shape, summing to 1
    """
    w = scipy.signal.get_window(window, nperseg)
    df = sample_rate_hz / nperseg
    nu = np.arange(-half_width_lines * oversample, half_width_lines * oversample + 1) / oversample * df
    n = np.arange(nperseg)
    W = np.exp(-2j * np.pi * np.outer(nu, n) / sample_rate_hz) @ w
    K = np.abs(W) ** 2
    return nu, K / K.sum()


def effective_averages(n_samples: int, nperseg: int, noverlap: int, window: str = "hann") -> float:
    """Effective number of independent averages of a Welch estimate.

    Overlapping segments are correlated; Welch (1967) gives the variance reduction
    1 / n_eff = (1 / K) (1 + 2 sum_l (1 - l/K) c(l)^2) with c(l) the window's overlap
    correlation at lag l segments, computed here from the window itself.
    """
    step = nperseg - noverlap
    K = 1 + (n_samples - nperseg) // step
    if K <= 1:
        return float(max(K, 1))
    w = scipy.signal.get_window(window, nperseg)
    energy = np.dot(w, w)
    acc = 1.0
    for lag in range(1, K):
        shift = lag * step
        if shift >= nperseg:
            break
        c = np.dot(w[shift:], w[: nperseg - shift]) / energy  # 0.167 for Hann at 50 %
        acc += 2.0 * (1.0 - lag / K) * c**2
    return K / acc


def default_nperseg(n_samples: int, sample_rate_hz: float, resolution_hz: float = 0.125,
                    min_averages: int = 8) -> int:
    """Segment length: a power of two giving about ``resolution_hz`` lines, with enough averages.

    The table's modes are lightly damped (half-power bandwidth about 0.6-0.9 Hz for the seed's
    parameters, 2 zeta f), so the lines must be several times finer than that to keep the
    window's leakage bias at the resonances small; at least ``min_averages`` segments
    (50 % overlap) keep the random error bounded.
    """
    target = int(2 ** np.ceil(np.log2(sample_rate_hz / resolution_hz)))
    limit = max(2 * n_samples // (min_averages + 1), 16)
    n = target
    while n > limit and n > 16:
        n //= 2
    return int(min(n, n_samples))
