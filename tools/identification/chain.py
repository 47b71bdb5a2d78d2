"""The measurement chain's timing offset and anti-aliasing low-pass, searched on a grid.

Shared by model updating (``avis identify``, :mod:`avis.tools.identification.updating`) and the
diagnosis's measurement layer (:mod:`avis.tools.diagnosis.measurement`), so both find the same
chain from the same data.

A timing offset of d samples between commands and readings multiplies each line's model FRF by
e^{-j w_f d T} (exact for whole samples, first order in the fractional part: the hold's
response to a fractional delay is not a pure phase, which the local fit that follows models
exactly). For a weighted residual y_f - e^{-j w_f d T} g_f (y the weighted measured FRFs, g the
weighted model's) the misfit is then, for every d at once,

    chi^2(d) = sum |y|^2 + sum |g|^2 - 2 Re sum_f e^{-j w_f d T} <y_f, g_f>,

one model evaluation and a matrix product over a fine grid of d: the offset is profiled
without evaluating the model per grid point, and a phase linear in frequency that wraps (a
whole-sample offset of several samples) is found where a local fit from 0 would not be.

A low-pass's group delay and an offset trade off at low frequency (both a phase linear in f);
only the filter's roll-off and its non-linear phase near the corner separate them, so
:func:`search_lowpass` searches order, corner and offset jointly: the model once per
(order, corner), the offset profiled.
"""
from __future__ import annotations

from typing import Callable, Iterable

import numpy as np

def offset_grid(latency_samples: int = 0) -> np.ndarray:
    """Offsets of the grid search [samples], 0.02 apart: -1..13 (both signs, up to a
    sigma-delta converter's latency), or, around a measured whole-sample latency K > 0,
    K - 4..K + 13 (a low-pass's group delay is part of the measured lag, not of the offset),
    never below -1. Rounded: exactly 0, not 9e-16."""
    k = int(latency_samples)
    lo = max(-1.0, k - 4.0) if k > 0 else -1.0
    return np.round(np.arange(lo, max(k, 0) + 13.0, 0.02), 9)


#: The grid without a measured latency.
OFFSET_GRID = offset_grid()
#: Remainders of the second, local profile [samples].
LOCAL_OFFSETS = np.round(np.arange(-0.1, 0.1001, 0.005), 9)


def offset_profile(y: np.ndarray, g: np.ndarray, freqs_hz: np.ndarray, sample_rate_hz: float,
                   offsets: np.ndarray = OFFSET_GRID, line_axis: int = 0) -> np.ndarray:
    """chi^2 = sum |y - e^{-j w d T} g|^2 for every offset d of ``offsets`` (module docstring).

    Parameters
    ----------
    y, g : ndarray, complex, same shape
        Weighted measured and model FRFs (any layout), the lines along ``line_axis``.
    freqs_hz : ndarray, shape (nf,)
        The lines.
    sample_rate_hz : float
    offsets : ndarray
        Offsets [samples].

    Returns
    -------
    ndarray, shape (len(offsets),)
    """
    y = np.moveaxis(np.asarray(y), line_axis, 0)
    g = np.moveaxis(np.asarray(g), line_axis, 0)
    if y.shape != g.shape:
        raise ValueError(f"measured and model arrays differ in shape: {y.shape} and {g.shape}")
    f = np.asarray(freqs_hz, float)
    if f.size != y.shape[0]:
        raise ValueError(f"{f.size} lines for {y.shape[0]} FRF lines")
    cross = np.sum((np.conj(y) * g).reshape(f.size, -1), axis=1)
    const = float(np.sum(np.abs(y) ** 2) + np.sum(np.abs(g) ** 2))
    return const - 2.0 * (_phases(np.asarray(offsets, float), f, float(sample_rate_hz)) @ cross).real


_PHASES: dict[tuple[bytes, bytes, float], np.ndarray] = {}


def _phases(offsets: np.ndarray, freqs_hz: np.ndarray, sample_rate_hz: float) -> np.ndarray:
    """e^{-j 2 pi f d / fs}, shape (n_offsets, nf), kept for the last few grids: a search calls
    the profile once per (order, corner) on the same lines, and the exponentials cost more
    than the product."""
    key = (offsets.tobytes(), freqs_hz.tobytes(), sample_rate_hz)
    ph = _PHASES.get(key)
    if ph is None:
        if len(_PHASES) >= 4:
            _PHASES.pop(next(iter(_PHASES)))
        ph = np.exp(-2j * np.pi * np.outer(offsets, freqs_hz) / sample_rate_hz)
        _PHASES[key] = ph
    return ph


def best_offset(y: np.ndarray, g: np.ndarray, freqs_hz: np.ndarray, sample_rate_hz: float,
                offsets: np.ndarray = OFFSET_GRID, line_axis: int = 0) -> tuple[float, float]:
    """The grid offset [samples] with the smallest :func:`offset_profile`, and that chi^2."""
    chi = offset_profile(y, g, freqs_hz, sample_rate_hz, offsets, line_axis)
    k = int(np.argmin(chi))
    # Rounded: a start a rounding error away from a whole sample (9e-16) is not a whole sample
    # to the hold's split into whole samples and a fraction, and stalls a finite-difference fit.
    return float(np.round(np.asarray(offsets)[k], 9)), float(chi[k])


def search_lowpass(weighted_model: Callable[[int, float, float], np.ndarray], y: np.ndarray, freqs_hz: np.ndarray,
                   sample_rate_hz: float, orders: Iterable[int], corners_hz: Iterable[float],
                   offsets: np.ndarray = OFFSET_GRID,
                   line_axis: int = 0) -> list[tuple[float, int, float, float]]:
    """Grid over (order, corner, offset): ``[(chi2, order, corner_hz, offset_samples), ...]``,
    the best point of each order, best first.

    The corner is refined around the coarse grid's best for each order before the orders are
    ranked. ``weighted_model(order, corner_hz, offset_samples)`` returns the weighted model FRFs g
    (shape of ``y``) read through a Butterworth low-pass of that order and corner with that
    timing offset. Per (order, corner) the offset is profiled twice: from the model at offset
    0 over ``offsets``, then from the model at that offset over +-:data:`LOCAL_OFFSETS`. The
    profile is only first order in a fractional offset, and how good that order is depends on
    the filter (a filter smooths the held force's jump, which a pure phase does not model), so
    ranking orders on the first profile alone would favour filters; the second is exact to
    first order in a small remainder.
    """
    corners = sorted(float(c) for c in corners_hz)

    def at(order: int, fc: float) -> tuple[float, int, float, float]:
        o1, _ = best_offset(y, weighted_model(order, fc, 0.0), freqs_hz, sample_rate_hz, offsets, line_axis)
        d, chi = best_offset(y, weighted_model(order, fc, o1), freqs_hz, sample_rate_hz, LOCAL_OFFSETS, line_axis)
        return chi, order, fc, float(np.round(o1 + d, 9))

    out = []
    for order in orders:
        pts = [at(int(order), fc) for fc in corners]
        if not pts:
            continue
        k = min(range(len(pts)), key=lambda i: pts[i][0])
        best = pts[k]
        if len(corners) > 2:
            # Order and corner trade off: rank the orders on a refined corner, not the coarse
            # grid's (four more corners between the best one's neighbours, geometrically).
            lo_c, hi_c = corners[max(k - 1, 0)], corners[min(k + 1, len(corners) - 1)]
            for fc in np.geomspace(lo_c, hi_c, 6)[1:-1]:
                best = min(best, at(int(order), float(fc)))
        out.append(best)
    return sorted(out)


#: Latencies up to this many samples (either sign) are looked for before FRFs are estimated.
MAX_LATENCY_SAMPLES = 64
#: Readings are realigned only from this latency on: below it the Welch segments' loss of
#: coherence, 1 - gamma^2 ~ (pi d / N)^2 / 3 for a Hann window, is far below the noise.
ALIGN_FROM_SAMPLES = 2


def phase_lag(X: np.ndarray, freqs_hz: np.ndarray, sample_rate_hz: float,
              max_lag: int = MAX_LATENCY_SAMPLES) -> int:
    """The whole-sample lag d whose phase e^{-j w d T} best explains the FRFs or cross spectra
    ``X`` (shape (nf, k), any line grid), by the phase transform: each column normalised to
    unit magnitude, r(d) = sum_k |sum_f X_k(f) e^{+j w_f d T}|, the argmax over |d| <= max_lag.

    The magnitude per column makes it blind to each column's sign (a sensor counted the other
    way), and the unit magnitude to the excitation's spectrum. Columns should have a phase that
    is flat but for the delay (a mass line).
    """
    f = np.asarray(freqs_hz, float)
    mag = np.abs(X)
    U = np.where(mag > 0, X / np.where(mag > 0, mag, 1.0), 0.0)
    lags = np.arange(-max_lag, max_lag + 1)
    E = np.exp(2j * np.pi * np.outer(lags, f) / float(sample_rate_hz))  # (lags, nf)
    r = np.abs(E @ U).sum(axis=1)
    return int(lags[int(np.argmax(r))])


def latency_samples(S: np.ndarray, freqs_hz: np.ndarray, sample_rate_hz: float,
                    band_hz: tuple[float, float]) -> int:
    """Whole-sample lag of the readings behind the forces, by the phase transform (GCC-PHAT).

    The lag is in rows of the recording: a reading in row n follows the force of row n - 1
    (recording format), so a chain with no latency gives 1.

    ``S``: cross spectra of the collocated pairs, G_{y_i u_i}, shape (nf, 4). Above the
    suspension resonances a collocated accelerance is a mass line (phase 0 or pi, eqs. 5-19),
    so what is left of each pair's phase over ``band_hz`` is the chain's delay
    (:func:`phase_lag`).

    Why this matters: a latency of d samples inside Hann-windowed Welch segments of N samples
    decorrelates u and y by 1 - gamma^2 ~ (pi d / N)^2 / 3 of the output power; at the table's
    signal-to-noise ratio (1e4 in amplitude) five samples at N = 2000 inflate the H1's noise
    estimate 15-35 times above 20 Hz and hide weak physics. Readings realigned by the whole-sample
    latency (the model multiplied by e^{+j w K T}) keep the noise estimate honest.
    """
    f = np.asarray(freqs_hz, float)
    keep = (f >= band_hz[0]) & (f <= band_hz[1])
    return phase_lag(S[keep], f[keep], sample_rate_hz)
