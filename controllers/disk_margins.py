"""Balanced disk margins (skew 0) from sampled sensitivities, SISO and for all loops at once.

Blight, Dailey & Gangsaas 1994; Seiler, Packard & Gahinet 2020. For a loop with sensitivity S the
balanced disk margin is alpha = 1 / max_w |S - 1/2|: any gain in
[(1 - alpha/2)/(1 + alpha/2), (1 + alpha/2)/(1 - alpha/2)] together with any phase up to
+-2 atan(alpha/2) keeps the loop stable. For several loops perturbed at once (independent complex
scalars on the diagonal) it is 1 / max_w mu(S - I/2). :func:`mu_upper_bound` bounds mu from
above with two diagonal scalings (identity and Perron), so that margin is guaranteed but may be
conservative. With slycot installed (the ``robust`` extra), :func:`all_loops_disk_margin` takes
python-control's ``disk_margins`` for the MIMO loop (SLICOT AB13MD: mu's upper bound at the
optimal diagonal scaling, which is mu itself for up to three scalar blocks and the tightest
D-scaled figure for four), and reports which one it used.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

#: How the all-loops margin was computed (:attr:`AllLoopsDiskMargin.method`).
EXACT = "exact (control.disk_margins, slycot)"
BOUND_NO_SLYCOT = "bound (slycot absent)"


def slycot_available() -> bool:
    """True when slycot (SLICOT for python-control) imports: MIMO disk margins, hinfsyn, balred."""
    try:
        import slycot  # noqa: F401
    except ImportError:
        return False
    return True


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


@dataclass(frozen=True)
class AllLoopsDiskMargin:
    """Balanced disk margin alpha [-] of all loops perturbed at once, bound and (with slycot) exact.

    Attributes
    ----------
    alpha : float
        The margin used: ``alpha_exact`` when computed, else ``alpha_bound``.
    alpha_bound : float
        1 / max mu_upper_bound(S - I/2): guaranteed, never above the exact value.
    alpha_exact : float or None
        1 / max mu(S - I/2) from control.disk_margins (None without slycot).
    method : str
        :data:`EXACT` or :data:`BOUND_NO_SLYCOT`.
    """

    alpha: float
    alpha_bound: float
    alpha_exact: float | None
    method: str


#: Frequencies of the first exact batch (those with the largest bound).
FIRST_BATCH = 8


def all_loops_disk_margin(Z: np.ndarray, loop: Any = None, omega_rad_per_s: np.ndarray | None = None,
                          exact: bool = True) -> AllLoopsDiskMargin:
    """The all-loops balanced disk margin from Z = S - I/2 on a grid, exact where slycot allows.

    mu(Z) <= mu_upper_bound(Z) at every frequency, so the grid's largest mu is at a frequency
    whose bound is at least the largest exact value found: the exact value is computed first
    where the bound is largest, then wherever the bound still exceeds the largest exact value
    (in practice a handful of the grid's points; each AB13MD call costs ~1 ms).

    Parameters
    ----------
    Z : ndarray, shape (nf, n, n)
        S - I/2 on the grid, S the sensitivity at the plant input.
    loop : control.StateSpace, optional
        The loop L (negative feedback, S = (I + L)^-1) for control.disk_margins; without it (or
        without ``omega_rad_per_s``) AB13MD is called on Z directly, as disk_margins does.
    omega_rad_per_s : ndarray, shape (nf,), optional
        The grid's frequencies [rad/s] (for ``loop``).
    exact : bool
        False: the bound only (method says so as if slycot were absent).

    Returns
    -------
    AllLoopsDiskMargin
    """
    b = mu_upper_bound(Z)
    a_bound = float(1.0 / np.max(b))
    if not (exact and slycot_available()):
        return AllLoopsDiskMargin(a_bound, a_bound, None, BOUND_NO_SLYCOT)
    mu = np.full(len(b), np.nan)
    todo = np.argsort(-b)[:FIRST_BATCH]
    while len(todo):
        mu[todo] = _mu_exact(Z, todo, loop, omega_rad_per_s)
        best = np.nanmax(mu)
        # (AB13MD's value may sit ~1e-12 above the bound where both are the optimal scaling.)
        todo = np.nonzero(np.isnan(mu) & (b > best * (1 - 1e-9)))[0]
    a_exact = float(1.0 / np.nanmax(mu))
    return AllLoopsDiskMargin(a_exact, a_bound, a_exact, EXACT)


def _mu_exact(Z: np.ndarray, idx: np.ndarray, loop: Any, omega: np.ndarray | None) -> np.ndarray:
    """mu(Z[idx]) for independent complex scalars (AB13MD), through control.disk_margins if it can."""
    if loop is not None and omega is not None:
        import control

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            DM, _, _ = control.disk_margins(loop, np.asarray(omega)[idx], skew=0.0, returnall=True)
        return 1.0 / np.asarray(DM, dtype=float)
    from slycot import ab13md

    n = Z.shape[1]
    return np.array([ab13md(np.asarray(Z[i], dtype=complex), np.ones(n, dtype=int), np.full(n, 2))[0] for i in idx])
