"""Statistics of the rig diagnosis: an honest noise floor and the model-order tests.

**Noise floor.** Where the input repeats, the output's spread over the periods is the noise
and nothing else (distortion repeats with the period). Where it does not, the local
polynomial method on the output counts the stochastic nonlinear distortion as noise (12-19 %
on a Silverbox record whose final residual is 0.65 %), so it says nothing about a nonlinear
rig. Instead the method is applied to the final model's held-out error against the input
(:func:`residual_floor`): whatever in the error is a smooth linear response to the input (a
resonance or a gain the model misses) the local model takes out, what is left is noise plus
the distortion the final model still leaves. That level is never above the final residual, so
a final residual well above it means linear dynamics are missing (``unexplained``); distortion
outside the library counts as noise there, which the document says.

**Model order.** An effect is kept when two tests agree (:func:`nested_f_test`,
:func:`held_out_test`): the equation-error fit with it is better by an F-test with the
effect's parameters counted (q extra columns against the fit's residual degrees of freedom),
and the held-out simulation error falls significantly: the same F-test on the held-out sums of
squares, the remaining error's degrees of freedom being its effective number of independent
samples (the errors of a resonant rig are correlated over its decay time). Neither test has a
fixed size of improvement: a small term the data clearly show is kept, one that only fits
noise is refused (both at ``ALPHA``).
"""
from __future__ import annotations

import numpy as np
import scipy.stats

from avis.tools.identification.excitation import local_polynomial_noise

#: F-test level for an effect's fit improvement.
ALPHA = 1e-3


def residual_floor(u: np.ndarray, err: np.ndarray) -> float:
    """Rms of the part of ``err`` that is not a smooth linear response to ``u`` (local polynomial method)."""
    e = np.asarray(err, float) - np.mean(err)
    var = local_polynomial_noise(np.asarray(u, float) - np.mean(u), e)
    # Parseval for the one-sided DFT: mean square = (2 sum |E_k|^2 - |E_0|^2) / n^2.
    return float(np.sqrt(2 * np.sum(var[1:]) / e.size**2))


def input_correlation(u: np.ndarray, err: np.ndarray, max_lag: int) -> dict[str, float]:
    """Largest normalised cross-correlation of the error with past and present input, and its 99.9 % bound."""
    n = err.size
    e = (err - err.mean()) / max(float(np.std(err)), 1e-300)
    x = (u - u.mean()) / max(float(np.std(u)), 1e-300)
    L = int(min(max(1, max_lag), n // 4))
    nfft = int(2 ** np.ceil(np.log2(2 * n)))
    c = np.fft.irfft(np.fft.rfft(e, nfft) * np.conj(np.fft.rfft(x, nfft)), nfft)[: L + 1] / n
    # Under independence each lag is N(0, 1/n); Bonferroni over the L + 1 lags.
    bound = float(scipy.stats.norm.isf(0.0005 / (L + 1)) / np.sqrt(n))
    return {"max_abs": float(np.max(np.abs(c))), "bound": bound, "lags": L}


def nested_f_test(rss0: float, dof0: int, rss1: float, dof1: int) -> float:
    """p-value of the F-test that the larger fit (rss1, dof1) explains more than noise would."""
    q = dof0 - dof1
    if q <= 0 or dof1 <= 0 or not rss1 > 0:
        return 1.0
    F = ((rss0 - rss1) / q) / (rss1 / dof1)
    return float(scipy.stats.f.sf(F, q, dof1)) if F > 0 else 1.0


def fit_refusal(effect: str, rss0: float, dof0: int, rss1: float, dof1: int,
                coulomb_N: float) -> tuple[float, str | None]:
    """Screen a candidate by its equation-error fit before it is simulated: (fit p-value, why refused or None).

    Refused when the fit with it is not better by the F-test of :func:`nested_f_test` at ``ALPHA``,
    or when dry friction comes out negative: energy fed in is not friction but a damping that
    falls with the velocity, which the fit may borrow it for (the Silverbox does).
    """
    pf = nested_f_test(rss0, dof0, rss1, dof1)
    if pf > ALPHA:
        return pf, f"fit F-test p = {pf:.2g} > {ALPHA:g}"
    if effect == "coulomb_friction" and coulomb_N <= 0:
        return pf, f"friction force {coulomb_N:.3g} <= 0 is not physical"
    return pf, None


def effective_samples(e: np.ndarray, max_lag: int) -> float:
    """Independent samples a correlated series' sum of squares is worth: n / (1 + 2 sum rho_k^2)."""
    n = e.size
    ec = e - e.mean()
    L = int(min(max(1, max_lag), n // 4))
    nfft = int(2 ** np.ceil(np.log2(2 * n)))
    acov = np.fft.irfft(np.abs(np.fft.rfft(ec, nfft)) ** 2, nfft)[: L + 1]
    rho = acov[1:] / max(acov[0], 1e-300)
    return float(n / (1.0 + 2.0 * np.sum(rho**2)))


def held_out_test(e0: np.ndarray, e1: np.ndarray, q: int, lag: int) -> tuple[float, float]:
    """Held-out F-test of the model with q more parameters (error e1) against the one without (e0).

    F = ((SSE0 - SSE1) / q) / (SSE1 / n_eff) against F(q, n_eff), n_eff from e1's own
    correlation (:func:`effective_samples`). Returns (F, p); a model that diverges is never better.
    """
    if not np.all(np.isfinite(e1)):
        return -float("inf"), 1.0
    if not np.all(np.isfinite(e0)):
        return float("inf"), 0.0
    n_eff = effective_samples(e1, lag)
    sse0, sse1 = float(np.sum(e0**2)), float(np.sum(e1**2))
    F = ((sse0 - sse1) / max(q, 1)) / max(sse1 / n_eff, 1e-300)
    return F, (float(scipy.stats.f.sf(F, max(q, 1), n_eff)) if F > 0 else 1.0)
