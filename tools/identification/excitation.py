"""Excitation signals as labs use them, period detection, and the best linear approximation.

Signals (all return an :class:`Excitation`, unit rms unless scaled):

* :func:`multisine`: random-phase or Schroeder-phase multisine on the lines of one period,
  optionally odd lines only and with a fraction of the excited lines left out at random
  (detection lines for nonlinear distortion, Pintelon and Schoukens, *System Identification:
  A Frequency Domain Approach*, 2nd ed., sections 3.4 and 4.3);
* :func:`swept_sine`: a logarithmic or linear chirp (``scipy.signal.chirp``);
* :func:`band_limited_noise`: Gaussian noise through a Butterworth band-pass;
* :func:`rising_noise`: band-limited noise whose amplitude rises continuously (linearly in
  time, never in steps), so every level between the two ends is visited.

:func:`detect_period` finds from the data whether, where and with what period a recording's
input repeats (it may repeat only in parts of it). :func:`best_linear_approximation` then
estimates, from the periods of each repeating part, the BLA G(f), its noise variance (from the
spread over periods) and the level of nonlinear distortion at the lines the input does not
excite: even lines and skipped odd lines inside the band and the lines above it. A linear
system puts nothing but noise there; output far above the noise at non-excited lines is direct
evidence of nonlinearity.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.signal

#: Lines whose input amplitude is below this fraction of the largest count as not excited.
EXCITED_FRACTION = 1e-2
#: Local mismatch (relative mean square over one period) below which a part repeats.
PERIODIC_TOLERANCE = 0.01


@dataclass(frozen=True)
class Excitation:
    """A generated excitation signal.

    Attributes
    ----------
    signal : ndarray, shape (n,)
    sample_rate_hz : float
    kind : str
    period_samples : int or None
        Samples per period for periodic signals, else None.
    excited_lines : ndarray of int
        FFT line indices (per period) that carry power, for periodic signals.
    """

    signal: np.ndarray = field(repr=False)
    sample_rate_hz: float
    kind: str
    period_samples: int | None = None
    excited_lines: np.ndarray = field(default_factory=lambda: np.zeros(0, int), repr=False)


def _lines(period: int, fs: float, band_hz: tuple[float, float], odd: bool, skip_fraction: float,
           rng: np.random.Generator) -> np.ndarray:
    df = fs / period
    lo = max(1, int(np.ceil(band_hz[0] / df)))
    hi = min(period // 2 - 1, int(np.floor(band_hz[1] / df)))
    if hi < lo:
        raise ValueError(f"band {band_hz} Hz holds no line of a {period}-sample period at {fs} Hz")
    k = np.arange(lo, hi + 1)
    if odd:
        k = k[k % 2 == 1]
    if skip_fraction > 0:
        # Random detection lines: one in every 1 / skip_fraction, chosen within each group so that
        # they spread over the whole band (Pintelon and Schoukens, "random odd multisine").
        group = max(2, int(round(1 / skip_fraction)))
        keep = np.ones(k.size, bool)
        for start in range(0, k.size, group):
            keep[start + rng.integers(0, min(group, k.size - start))] = False
        k = k[keep]
    return k


def multisine(period_samples: int, n_periods: int, sample_rate_hz: float, band_hz: tuple[float, float], *,
              phases: str = "random", odd: bool = False, skip_fraction: float = 0.0, seed: int = 0) -> Excitation:
    """A multisine with equal amplitudes on the chosen lines of one period, repeated.

    Parameters
    ----------
    period_samples, n_periods : int
    sample_rate_hz : float
    band_hz : (float, float)
        Lowest and highest excited frequency [Hz].
    phases : str
        ``random`` (uniform random phases) or ``schroeder`` (phi_k = -pi k (k - 1) / K over the
        K excited lines: a low crest factor, the signal sweeps through the band each period).
    odd : bool
        Excite odd lines only, so even-order distortion falls on the even lines.
    skip_fraction : float
        Fraction of the (odd) lines left out at random as detection lines for odd distortion.
    seed : int
    """
    if phases not in ("random", "schroeder"):
        raise ValueError(f"phases must be random or schroeder, got {phases!r}")
    rng = np.random.default_rng(seed)
    k = _lines(period_samples, sample_rate_hz, band_hz, odd, skip_fraction, rng)
    spec = np.zeros(period_samples // 2 + 1, complex)
    if phases == "random":
        phi = rng.uniform(0, 2 * np.pi, k.size)
    else:
        idx = np.arange(1, k.size + 1)
        phi = -np.pi * idx * (idx - 1) / k.size
    spec[k] = np.exp(1j * phi)
    one = np.fft.irfft(spec, period_samples)
    one /= np.sqrt(np.mean(one**2))
    kind = ("odd_" if odd else "") + f"{phases}_multisine"
    return Excitation(np.tile(one, n_periods), float(sample_rate_hz), kind, period_samples, k)


def swept_sine(duration_s: float, sample_rate_hz: float, band_hz: tuple[float, float], *,
               method: str = "logarithmic") -> Excitation:
    """A sine sweeping from band_hz[0] to band_hz[1] over the duration (unit rms)."""
    t = np.arange(int(round(duration_s * sample_rate_hz))) / sample_rate_hz
    x = scipy.signal.chirp(t, band_hz[0], t[-1], band_hz[1], method=method)
    return Excitation(x * np.sqrt(2), float(sample_rate_hz), "swept_sine")


def band_limited_noise(duration_s: float, sample_rate_hz: float, band_hz: tuple[float, float], *,
                       seed: int = 0, order: int = 4) -> Excitation:
    """Gaussian noise through a Butterworth band-pass (zero phase), unit rms."""
    n = int(round(duration_s * sample_rate_hz))
    rng = np.random.default_rng(seed)
    sos = scipy.signal.butter(order, band_hz, btype="bandpass", fs=sample_rate_hz, output="sos")
    x = scipy.signal.sosfiltfilt(sos, rng.standard_normal(n))
    return Excitation(x / np.std(x), float(sample_rate_hz), "band_limited_noise")


def rising_noise(duration_s: float, sample_rate_hz: float, band_hz: tuple[float, float], *,
                 start_fraction: float = 0.05, seed: int = 0) -> Excitation:
    """Band-limited noise whose amplitude rises linearly from ``start_fraction`` to 1.

    The envelope is continuous, so the record visits every level between its ends; the level
    dependence of a nonlinear response shows as a smooth trend, not as steps.
    """
    base = band_limited_noise(duration_s, sample_rate_hz, band_hz, seed=seed)
    env = np.linspace(start_fraction, 1.0, base.signal.size)
    return Excitation(base.signal * env, float(sample_rate_hz), "rising_noise")


@dataclass(frozen=True)
class PeriodicPart:
    """Where a recording's input repeats: samples [start, stop) hold whole periods."""

    start: int
    stop: int
    period_samples: int

    @property
    def n_periods(self) -> int:
        return (self.stop - self.start) // self.period_samples


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _parts_for(u: np.ndarray, P: int, min_periods: int, min_samples: int) -> list[PeriodicPart]:
    n = u.size
    diff2 = (u[P:] - u[:-P]) ** 2
    # Running sums over windows of P samples: mismatch of the window [i, i + P) with its next period.
    c_num = np.concatenate([[0.0], np.cumsum(diff2)])
    c_den = np.concatenate([[0.0], np.cumsum(u[: n - P] ** 2)])
    num = c_num[P:] - c_num[:-P]
    den = c_den[P:] - c_den[:-P] + 1e-300
    ok = num / den < PERIODIC_TOLERANCE
    parts = []
    for a, b in _runs(ok):
        # Window starts a..b-1 all match their next period: samples [a, b - 1 + 2P) repeat.
        start, stop = int(a), int(min(n, b - 1 + 2 * P))
        count = (stop - start) // P
        if count >= min_periods and count * P >= min_samples:
            parts.append(PeriodicPart(start, start + count * P, P))
    return parts


def detect_period(u: np.ndarray, *, min_period: int = 8, min_periods: int = 2, min_samples: int = 256,
                  candidates: int = 12) -> list[PeriodicPart]:
    """Find the parts of a signal that repeat, and their period, from the data alone.

    Candidate periods are the highest peaks of the (FFT) autocorrelation; each is checked
    sample by sample: a part repeats with period P where the mean square difference between
    a window of P samples and the next one stays below 1 % of the signal's mean square
    (:data:`PERIODIC_TOLERANCE`). Multiples of a period also match, so the smallest period
    that covers as many samples as the best one (within 10 %) wins.

    Parameters
    ----------
    u : ndarray, shape (n,)
        The input (the excitation), which is what repeats; the output also carries noise.
    min_period : int
        Shortest period considered [samples].
    min_periods : int
        A part must hold at least this many whole periods ...
    min_samples : int
        ... and this many samples: a smooth (oversampled) signal matches itself over a few
        short windows by chance.
    candidates : int
        Autocorrelation peaks checked.

    Returns
    -------
    list of PeriodicPart
        Empty when nothing repeats; else every part with the chosen period, in time order.
    """
    u = np.asarray(u, float) - np.mean(u)
    n = u.size
    if n < 2 * min_period * min_periods or not np.any(u):
        return []
    spec = np.fft.rfft(u, 2 * n)
    ac = np.fft.irfft(np.abs(spec) ** 2)[: n // min_periods + 1]
    ac /= ac[0]
    lag = np.arange(ac.size)
    peaks, _ = scipy.signal.find_peaks(ac)
    peaks = peaks[(peaks >= min_period) & (lag[peaks] * min_periods <= n)]
    if peaks.size == 0:
        return []
    order = peaks[np.argsort(ac[peaks])[::-1][:candidates]]
    best: dict[int, list[PeriodicPart]] = {}
    for P in sorted(set(int(p) for p in order)):
        for Q in (P - 1, P, P + 1):  # the peak may sit one lag off the true period
            if Q >= min_period:
                parts = _parts_for(u, Q, min_periods, min_samples)
                if parts:
                    best[Q] = parts
    if not best:
        return []
    covered = {P: sum(p.stop - p.start for p in parts) for P, parts in best.items()}
    top = max(covered.values())
    P = min(P for P, c in covered.items() if c >= 0.9 * top)
    return best[P]


@dataclass(frozen=True)
class Bla:
    """Best linear approximation from the periods of one repeating part.

    Attributes
    ----------
    freqs_hz : ndarray
        Frequencies of the excited lines.
    G : ndarray, complex
        BLA at the excited lines (output / input, averaged over periods).
    G_std : ndarray
        Standard deviation of G from the noise (spread over periods, divided by sqrt(P)).
    line_freqs_hz : ndarray
        All lines 1..P/2 of one period.
    excited : ndarray of bool
        Per line, whether the input excites it.
    output_level : ndarray
        |mean Y| per line (one period's DFT, averaged over periods).
    noise_level : ndarray
        Standard deviation of mean Y per line from the spread over periods.
    n_periods : int
    part : PeriodicPart
    """

    freqs_hz: np.ndarray
    G: np.ndarray
    G_std: np.ndarray
    line_freqs_hz: np.ndarray
    excited: np.ndarray
    output_level: np.ndarray
    noise_level: np.ndarray
    n_periods: int
    part: PeriodicPart

    def distortion(self) -> dict[str, dict[str, float]]:
        """Output power at non-excited lines relative to the noise, by group of lines.

        Groups: ``even_in_band`` and ``odd_in_band`` (non-excited lines below the highest
        excited line; even-order distortion lands on even lines, odd-order on odd ones) and
        ``above_band`` (up to the Nyquist frequency: harmonics and intermodulation products).
        Per group: the number of lines, the median and the largest power ratio to the noise,
        and the fraction of lines above 10 x the noise power (chi^2 with 2 degrees of freedom
        exceeds 10 with probability e^-5 under pure noise).
        """
        k = np.arange(1, self.excited.size + 1)
        ratio = self.output_level**2 / np.maximum(self.noise_level**2, 1e-300)
        top = k[self.excited].max() if self.excited.any() else 0
        groups = {
            "even_in_band": (~self.excited) & (k <= top) & (k % 2 == 0),
            "odd_in_band": (~self.excited) & (k <= top) & (k % 2 == 1),
            "above_band": (~self.excited) & (k > top),
        }
        out = {}
        for name, m in groups.items():
            if m.sum() == 0:
                continue
            r = ratio[m]
            out[name] = {"lines": int(m.sum()), "median_power_ratio": float(np.median(r)),
                         "max_power_ratio": float(r.max()), "fraction_above_10x": float(np.mean(r > 10))}
        return out

    def nonlinear(self) -> bool:
        """True when non-excited lines carry output well above the noise.

        Under noise alone the fraction of lines above 10 x the noise power is e^-5 (0.7 %);
        a group with more than 5 % of its lines there (at least three lines) is distortion.
        """
        return any(g["fraction_above_10x"] > 0.05 and g["fraction_above_10x"] * g["lines"] >= 3
                   for g in self.distortion().values())


def best_linear_approximation(u: np.ndarray, y: np.ndarray, sample_rate_hz: float, part: PeriodicPart, *,
                              skip_periods: int = 1) -> Bla:
    """The BLA and its noise and distortion levels from the periods of one repeating part.

    The first ``skip_periods`` periods are dropped (the transient of the system settling into
    the periodic steady state). The noise variance of each line comes from the spread of the
    per-period spectra (Pintelon and Schoukens, eq. 2-39 ff.): that spread holds noise only,
    because the nonlinear distortion of a periodic input is itself periodic.
    """
    P = part.period_samples
    use = max(2, part.n_periods - skip_periods)
    first = part.stop - use * P
    U = np.fft.rfft(np.asarray(u[first:part.stop], float).reshape(use, P), axis=1)[:, 1: P // 2 + 1]
    Y = np.fft.rfft(np.asarray(y[first:part.stop], float).reshape(use, P), axis=1)[:, 1: P // 2 + 1]
    Um, Ym = U.mean(0), Y.mean(0)
    var_Y = Y.var(0, ddof=1) / use
    amp = np.abs(Um)
    excited = amp > EXCITED_FRACTION * amp.max()
    lines = np.arange(1, P // 2 + 1) * sample_rate_hz / P
    G = Ym[excited] / Um[excited]
    G_std = np.sqrt(var_Y[excited]) / amp[excited]
    return Bla(lines[excited], G, G_std, lines, excited, np.abs(Ym), np.sqrt(var_Y), use, part)


def local_polynomial_noise(u: np.ndarray, y: np.ndarray, *, half_width: int = 4, degree: int = 2) -> np.ndarray:
    """Output noise variance per DFT line for a non-periodic input (local polynomial method).

    Around each line k the output DFT is fitted as Y(k + r) = G_k(r) U(k + r) + T_k(r) over
    r = -half_width..half_width, with G_k and T_k (the leakage/transient term) polynomials of
    ``degree`` in r (Pintelon, Schoukens, Vandersteen and Barbe, "Estimation of nonparametric
    noise and FRF models for multivariable systems", MSSP 2010). What the smooth local model
    cannot follow is noise; stochastic nonlinear distortion counts as noise too, so for a
    nonlinear system the level is an upper bound of the measurement noise.

    Returns
    -------
    ndarray, shape (n // 2 + 1,)
        Variance of Y per line (DFT units), edges filled from the nearest estimate.
    """
    U = np.fft.rfft(np.asarray(u, float))
    Y = np.fft.rfft(np.asarray(y, float))
    nl = U.size
    R = int(half_width)
    r = np.arange(-R, R + 1)
    npar = 2 * (degree + 1)
    dof = r.size - npar
    if dof < 1 or nl < r.size + 2:
        raise ValueError("local polynomial method: too few lines for the window")
    centres = np.arange(R, nl - R)
    idx = centres[:, None] + r[None, :]
    powers = r[None, :, None] ** np.arange(degree + 1)[None, None, :]
    K = np.concatenate([U[idx][:, :, None] * powers, np.broadcast_to(powers, (centres.size, r.size, degree + 1))],
                       axis=2).astype(complex)
    # Residual projection per line: Y - K (K^+ Y), batched.
    Kp = np.linalg.pinv(K)
    fit = np.einsum("lij,ljk,lk->li", K, Kp, Y[idx])
    res = Y[idx] - fit
    # The residual of a least-squares fit has dof / (2R + 1) of the noise power per line.
    var = np.sum(np.abs(res) ** 2, axis=1) / dof
    out = np.empty(nl)
    out[centres] = var
    out[:R], out[nl - R:] = var[0], var[-1]
    return out
