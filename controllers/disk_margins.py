"""Balanced disk margins (skew 0) from sampled sensitivities, SISO and for all loops at once.

Blight, Dailey & Gangsaas 1994; Seiler, Packard & Gahinet 2020. For a loop with sensitivity S the
balanced disk margin is alpha = 1 / max_w |S - 1/2|: any gain in
[(1 - alpha/2)/(1 + alpha/2), (1 + alpha/2)/(1 - alpha/2)] together with any phase up to
+-2 atan(alpha/2) keeps the loop stable. For several loops perturbed at once (independent complex
scalars on the diagonal) it is 1 / max_w mu(S - I/2), bounded here from above so the margin
reported is guaranteed. python-control's ``disk_margins`` does the SISO case the same way and
needs slycot for the MIMO one.
"""
from __future__ import annotations

import numpy as np


def disk_margin_siso(S: np.ndarray) -> float:
    """Balanced disk margin alpha = 1 / max |S - 1/2| of a SISO sensitivity on a grid."""
    return float(1.0 / np.max(np.abs(S - 0.5)))


def mu_upper_bound(M: np.ndarray) -> np.ndarray:
    """Upper bound of mu for independent complex scalars on the diagonal, per frequency.

    M has shape (nf, n, n). Any positive diagonal D gives mu(M) <= sigma_max(D M D^-1); the
    smaller of D = I and the Perron scaling d_i = sqrt(u_i / v_i) (left / right Perron vectors
    of |M|, the classical near-optimal choice; Safonov 1982) is returned.
    """
    s_id = np.linalg.norm(M, ord=2, axis=(1, 2))
    # Only where the unscaled bound is near its maximum can scaling change the maximum; elsewhere
    # s_id itself is kept (still an upper bound).
    near = s_id > 0.7 * s_id.max()
    out = s_id.copy()
    M = M[near]
    # Perron vectors of |M| (made irreducible by a tiny positive floor, so they are positive).
    A = np.abs(M)
    A = A + 1e-12 * A.max(axis=(1, 2), keepdims=True) + 1e-300

    def perron(X: np.ndarray) -> np.ndarray:
        lam, vec = np.linalg.eig(X)
        k = np.argmax(lam.real, axis=1)
        return np.abs(np.take_along_axis(vec, k[:, None, None], axis=2)[:, :, 0])

    v, u = perron(A), perron(np.swapaxes(A, 1, 2))
    d = np.sqrt(u / v)                   # D A D^-1 then has equal left and right Perron vectors
    Ms = d[:, :, None] * M / d[:, None, :]
    out[near] = np.minimum(s_id[near], np.linalg.norm(Ms, ord=2, axis=(1, 2)))
    return out


def margins_from_alpha(alpha: float) -> tuple[float, float]:
    """(+-gain margin [dB], +-phase margin [deg]) of a balanced disk of size alpha."""
    if alpha >= 2.0:
        return float("inf"), float(np.degrees(2 * np.arctan(alpha / 2)))
    g = (1 + alpha / 2) / (1 - alpha / 2)
    return float(20 * np.log10(g)), float(np.degrees(2 * np.arctan(alpha / 2)))
