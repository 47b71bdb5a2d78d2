"""The sampled-data frequency response: what a recording of a continuous plant sees.

One function, :func:`sampled_frf`, used by identification (model updating), diagnosis and the
simulator's truth FRF. A continuous LTI system x' = A x + B w, s = C x + D w (seed eq. 35 with
seed-notes item 1, or any augmented form of it) is driven by sampled inputs and read by an ADC:

* the input is held over each sample interval (``hold="zoh"``, a DAC: the force commands) or
  linear between its samples (``hold="foh"``, a smooth signal such as the floor motion);
* a delay ``delay_s`` of any value and sign (n T + tau', 0 <= tau' < T) keeps the previous
  held input on for tau' of each interval and the new one for the rest (the modified
  z-transform), and shifts by n whole samples (z^-n, n < 0 an advance);
* row k of a recording holds the input w[k] and the reading taken at t_k, before w[k] acts:

  - ``adc="point"``: the signal sampled just before the new input acts,
    H(z) = z^-n [C (zI - Phi)^-1 (Gamma2 + Gamma1 z^-1) + D z^-1];
  - ``adc="integrating"``: the mean of the signal over the interval just ended (an
    integrating converter, a boxcar anti-alias filter): with the output integral as an extra
    state, H(z) = z^-n z^-1 / T [C_z (zI - Phi)^-1 (Gamma2 + Gamma1 z^-1) + E2 + E1 z^-1].
    This is G(j w) e^(-j w T) to O((w T)^2).

By time invariance a reading taken ``o`` samples later than the model assumes is the same as
``o T`` more delay on the input, so a timing offset between commands and readings is a
``delay_s`` here.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg

#: How a reading is taken from the continuous signal over one sample interval.
ADC_CONVENTIONS = ("integrating", "point")
#: How an input behaves between its samples.
HOLDS = ("zoh", "foh")


def zoh_blocks(A: np.ndarray, B: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{A t}, int_0^t e^{A s} ds B) from one matrix exponential (Van Loan)."""
    n, m = B.shape
    aug = np.zeros((n + m, n + m), dtype=np.result_type(A, B, float))
    aug[:n, :n], aug[:n, n:] = A * t, B * t
    E = scipy.linalg.expm(aug)
    return E[:n, :n], E[:n, n:]


def hold_blocks(A: np.ndarray, B: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact step over t for an input that ramps linearly from w0 to w1.

    x(t) = Phi x0 + Gamma0 w0 + Gamma1 (w1 - w0), all three from one matrix exponential of
    [[A t, B t, 0], [0, 0, I], [0, 0, 0]]; Gamma0 is the ZOH input matrix, Gamma1 the ramp's.
    """
    n, m = A.shape[0], B.shape[1]
    big = np.zeros((n + 2 * m, n + 2 * m), dtype=np.result_type(A, B, float))
    big[:n, :n] = A * t
    big[:n, n:n + m] = B * t
    big[n:n + m, n + m:] = np.eye(m)
    E = scipy.linalg.expm(big)
    return E[:n, :n], E[:n, n:n + m], E[:n, n + m:]


def split_delay(delay_s: float, period_s: float) -> tuple[int, float]:
    """(n, tau') with delay = n T + tau', n an integer (negative for an advance), 0 <= tau' < T."""
    n_int = int(math.floor(delay_s / period_s + 1e-9))
    frac = delay_s - n_int * period_s
    return n_int, (0.0 if frac < 1e-9 * period_s else frac)


def sampled_frf(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, freqs_hz: np.ndarray,
                sample_rate_hz: float, *, delay_s: float = 0.0, adc: str = "integrating",
                hold: str = "zoh") -> np.ndarray:
    """FRF from recorded inputs to recorded readings of a continuous system, shape (nf, p, m).

    Parameters
    ----------
    A, B, C, D : ndarray
        Continuous-time system x' = A x + B w, s = C x + D w.
    freqs_hz : array_like
        Frequencies [Hz].
    sample_rate_hz : float
        Sample rate of the recording [Hz].
    delay_s : float
        Delay from the recorded input to its effect [s], any sign (module docstring).
    adc : str
        ``integrating`` (mean over the interval just ended) or ``point``.
    hold : str
        ``zoh`` (held input) or ``foh`` (linear between samples; no delay then).

    Returns
    -------
    ndarray, complex, shape (nf, p, m)
    """
    if adc not in ADC_CONVENTIONS:
        raise ValueError(f"unknown adc {adc!r}: {' or '.join(ADC_CONVENTIONS)}")
    if hold not in HOLDS:
        raise ValueError(f"unknown hold {hold!r}: {' or '.join(HOLDS)}")
    f = np.asarray(freqs_hz, dtype=float)
    T = 1.0 / float(sample_rate_hz)
    n_int, frac = split_delay(float(delay_s), T)
    if hold == "foh" and (n_int or frac):
        raise ValueError("a delayed first-order-hold input is not supported")
    n, m = B.shape
    p = C.shape[0]
    if adc == "integrating":
        Aa = np.zeros((n + p, n + p), dtype=np.result_type(A, C, float))
        Aa[:n, :n], Aa[n:, :n] = A, C
        Ba = np.vstack([B, D])
    else:
        Aa, Ba = A, B
    if hold == "foh":
        Phia, G0, G1 = hold_blocks(Aa, Ba, T)
        # w(t) = (1 - t/T) w[k] + (t/T) w[k+1]: (G0 - G1) w[k] + G1 w[k+1], i.e. "old" = the
        # sample at the start and "new" = z times it (written as Gam1 z^-1 after scaling by z).
        Gam_new, Gam_old, lead = G1, G0 - G1, True
    elif frac > 0:
        P2, G2 = zoh_blocks(Aa, Ba, T - frac)
        P1, G1_ = zoh_blocks(Aa, Ba, frac)
        Phia, Gam_new, Gam_old, lead = P2 @ P1, G2, P2 @ G1_, False
    else:
        Phia, Gam_new = zoh_blocks(Aa, Ba, T)
        Gam_old, lead = np.zeros_like(Gam_new), False
    Phi, Gam2, Gam1 = Phia[:n, :n], Gam_new[:n], Gam_old[:n]
    if adc == "integrating":
        Cr, E2, E1, Dz = Phia[n:, :n] / T, Gam_new[n:] / T, Gam_old[n:] / T, None
    else:
        Cr, E2, E1, Dz = C, None, None, D
    z = np.exp(2j * np.pi * f * T)
    zi = 1.0 / z
    # Modal form of Phi: (zI - Phi)^-1 = V diag(1 / (z - lam)) V^-1, O(nf n) instead of a
    # solve per line; a badly conditioned eigenbasis (near-defective Phi) falls back to solves.
    lam, V = np.linalg.eig(Phi)
    if np.linalg.cond(V) < 1e8:
        CV = Cr @ V
        W2, W1 = np.linalg.solve(V, Gam2), np.linalg.solve(V, Gam1)
        with np.errstate(divide="ignore", invalid="ignore"):  # a pole on a line: the fit rejects it
            r = 1.0 / (z[:, None] - lam[None, :])
        # Residue matrices R_k = CV[:, k] W[k, :]: H is then one matrix product over the lines.
        R2 = np.einsum("ik,kj->kij", CV, W2).reshape(lam.size, -1)
        R1 = np.einsum("ik,kj->kij", CV, W1).reshape(lam.size, -1)
        with np.errstate(invalid="ignore", over="ignore"):
            H = (r @ R2 + (r * zi[:, None]) @ R1).reshape(f.size, p, m)
    else:
        rhs = Gam2[None] + Gam1[None] * zi[:, None, None]
        X = np.linalg.solve(z[:, None, None] * np.eye(n) - Phi, rhs)
        H = np.einsum("ik,fkj->fij", Cr, X)
    if adc == "integrating":
        H = (H + E2[None] + E1[None] * zi[:, None, None]) * zi[:, None, None]
    else:
        assert Dz is not None  # set for point sampling above
        H = H + Dz[None] * zi[:, None, None]
    if lead:
        # The FOH "new" sample is w[k+1] = z w[k], the "old" one w[k]: everything above was
        # written per z^-1 of the old slot, so multiply by z.
        H = H * z[:, None, None]
    return H * (zi ** n_int)[:, None, None]
