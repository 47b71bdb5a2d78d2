"""The measurement chain between the plant and a recording: timing, sampling convention, filter.

What an acquisition does to the sampled FRF, in the same exact sampled-data terms as
:mod:`avis.plant.sampled`:

* a signed timing offset between commands and readings of ``offset_samples`` (+ = the readings
  come later than the model assumes: converter latency, channel skew; -0.5 = readings taken at
  the instant the new command acts instead of averaged over the interval before it). By time
  invariance it is ``offset_samples T`` more delay on the input of the sampled response;
* the sampling convention, ``point`` or ``integrating`` (:data:`avis.plant.sampled.ADC_CONVENTIONS`);
* a sensor-side anti-aliasing low-pass before the converter: Butterworth of ``order`` and
  ``corner_hz``, identical on every channel.

The low-pass acts on the continuous signal, so its images above Nyquist are filtered too; it
is evaluated exactly without adding 4 x order states: with L(s) = sum_j r_j / (s - p_j) and
G(s) = C (sI - A)^-1 B + D,

    G(s) L(s) = C (sI - A)^-1 B_L + sum_j r_j G(p_j) / (s - p_j),  B_L = sum_j r_j (A - p_j I)^-1 B

(partial fractions; the filter is strictly proper), i.e. one sampled response of the plant with
a different input matrix plus one scalar sampled response per filter pole.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from avis.plant.sampled import ADC_CONVENTIONS, sampled_frf

#: Anti-aliasing filter orders the chain knows. A first-order sensor low-pass is the same
#: transfer as a first-order actuator lag (scalar filters commute), so it is the catalogue's
#: ``actuator_lag``; the chain starts at order 2.
LOWPASS_ORDERS = (2, 3, 4, 5, 6, 7, 8)


@dataclass(frozen=True)
class MeasurementChain:
    """How the readings of a recording relate to the continuous sensor signals.

    Attributes
    ----------
    adc : str
        ``integrating`` (mean over the interval just ended) or ``point``.
    offset_samples : float
        Signed timing offset, + = readings later than the model assumes [samples].
    lowpass_hz : float or None
        Corner of the anti-aliasing Butterworth low-pass [Hz]; None: none.
    lowpass_order : int or None
    """

    adc: str = "integrating"
    offset_samples: float = 0.0
    lowpass_hz: float | None = None
    lowpass_order: int | None = None

    def __post_init__(self) -> None:
        if self.adc not in ADC_CONVENTIONS:
            raise ValueError(f"adc must be {' or '.join(ADC_CONVENTIONS)}, got {self.adc!r}")
        if not np.isfinite(self.offset_samples):
            raise ValueError(f"offset_samples must be finite, got {self.offset_samples!r}")
        if (self.lowpass_hz is None) != (self.lowpass_order is None):
            raise ValueError("give both lowpass_hz and lowpass_order, or neither")
        if self.lowpass_hz is not None:
            if not (np.isfinite(self.lowpass_hz) and self.lowpass_hz > 0):
                raise ValueError(f"lowpass_hz must be > 0, got {self.lowpass_hz!r}")
            if self.lowpass_order not in LOWPASS_ORDERS:
                raise ValueError(f"lowpass_order must be one of {LOWPASS_ORDERS}, got {self.lowpass_order!r}")

    def with_(self, **changes: object) -> "MeasurementChain":
        from dataclasses import replace

        return replace(self, **changes)


def butterworth_poles(corner_hz: float, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Poles p_j [rad/s] and residues r_j of the unity-DC-gain Butterworth L(s) = sum r_j / (s - p_j)."""
    _, p, _ = scipy.signal.buttap(int(order))
    p = p * 2 * np.pi * float(corner_hz)
    k = np.prod(-p)
    r = np.array([k / np.prod([pj - pi for i, pi in enumerate(p) if i != j]) for j, pj in enumerate(p)])
    return p, r


def lowpass_response(corner_hz: float, order: int, freqs_hz: np.ndarray) -> np.ndarray:
    """L(j 2 pi f) of the Butterworth low-pass (continuous), complex, shape (nf,)."""
    p, r = butterworth_poles(corner_hz, order)
    s = 2j * np.pi * np.asarray(freqs_hz, dtype=float)
    return np.sum(r[None, :] / (s[:, None] - p[None, :]), axis=1)


def lowpass_group_delay_s(corner_hz: float, order: int) -> float:
    """Group delay of the Butterworth low-pass at low frequency, sum_j -Re(p_j) / |p_j|^2 [s]."""
    p, _ = butterworth_poles(corner_hz, order)
    return float(np.sum(-p.real / np.abs(p) ** 2))


def chain_frf(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, freqs_hz: np.ndarray,
              sample_rate_hz: float, chain: MeasurementChain, delay_s: float = 0.0) -> np.ndarray:
    """Sampled FRF of x' = A x + B u, y = C x + D u read through a measurement chain, (nf, p, m).

    ``delay_s`` is the plant's own transport delay (command to force); the chain's offset adds
    ``offset_samples / sample_rate_hz`` to it.
    """
    T = 1.0 / float(sample_rate_hz)
    delay = float(delay_s) + chain.offset_samples * T
    if chain.lowpass_hz is None:
        return sampled_frf(A, B, C, D, freqs_hz, sample_rate_hz, delay_s=delay, adc=chain.adc)
    p, r = butterworth_poles(chain.lowpass_hz, chain.lowpass_order)  # type: ignore[arg-type]
    n = A.shape[0]
    eye = np.eye(n)
    B_L = np.zeros(B.shape, dtype=complex)
    Gp = []
    for pj, rj in zip(p, r):
        X = np.linalg.solve(A - pj * eye, B)  # (A - p I)^-1 B
        B_L += rj * X
        Gp.append(-C @ X + D)  # G(p) = C (pI - A)^-1 B + D
    # Conjugate pole pairs make B_L real (to rounding).
    H = sampled_frf(A, B_L.real, C, np.zeros_like(D, dtype=float), freqs_hz, sample_rate_hz, delay_s=delay,
                    adc=chain.adc).astype(complex)
    one = np.ones((1, 1))
    for pj, rj, G in zip(p, r, Gp):
        h = sampled_frf(np.array([[pj]]), one, one, np.zeros((1, 1)), freqs_hz, sample_rate_hz, delay_s=delay,
                        adc=chain.adc)[:, 0, 0]
        H = H + (rj * h)[:, None, None] * G[None]
    return H
