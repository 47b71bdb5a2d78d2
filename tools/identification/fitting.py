"""The generic FRF fitter: weighted nonlinear least squares of any FRF model to measured FRFs.

:func:`fit_frf_model` fits H(theta) to measured FRFs (scipy.optimize.least_squares with a
Jacobian) and returns the estimate, its standard deviations and correlations from the Jacobian
scaled by the residual variance, and the misfit before/after per FRF (:func:`relative_misfit`).
Model updating of the table (:mod:`avis.tools.identification.updating`), the rigs
(:mod:`avis.tools.identification.rigs`) and the diagnosis use it with their own models.

Residual (response function method, Ewins ch. 5): r = w (H_model - H_measured) on every line
and FRF pair, real and imaginary parts stacked; with w = 1 / sigma_H the cost is a chi-square.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import scipy.ndimage
import scipy.optimize

from avis.tools.identification.frf import FrfEstimate

#: Lines over which the noise variance is averaged for the coherence weights.
NOISE_SMOOTHING_LINES = 9

ModelFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit_frf_model`.

    Attributes
    ----------
    names : tuple of str
    values, values0 : ndarray, shape (n_par,)
        Estimated and starting parameter values (physical units).
    std : ndarray, shape (n_par,)
        Standard deviations (physical units) from (J^T J)^-1 s^2, s^2 the residual variance.
    corr : ndarray, shape (n_par, n_par)
        Correlation matrix of the estimates.
    cov : ndarray, shape (n_par, n_par)
    jacobian : ndarray, shape (n_res, n_par)
        d residual / d parameter (physical units) at the solution.
    H_before, H_after : ndarray, complex, shape (nf, ny, nu)
        Model FRFs at the start and at the solution on the fitted lines.
    residual_before, residual_after : float
        Misfit of the start / fitted model, :func:`relative_misfit` over all fitted lines [-].
    per_frf_before, per_frf_after : ndarray, shape (ny, nu)
        The same per FRF pair.
    chi2_before, chi2_after : float
        2 sum |w dH|^2 / (degrees of freedom): about 1 when the weights are 1 / sigma_H and the
        model is right, larger when the model misses something the data resolve.
    n_residuals : int
    singular_values : ndarray
        Of the scaled Jacobian; a tiny one means a parameter combination the data cannot see.
    identifiable : bool
        False when the scaled Jacobian is rank deficient (condition > 1e8).
    success : bool
    message : str
    nfev : int
    """

    names: tuple[str, ...]
    values: np.ndarray
    values0: np.ndarray
    std: np.ndarray
    corr: np.ndarray
    cov: np.ndarray
    jacobian: np.ndarray = field(repr=False)
    H_before: np.ndarray = field(repr=False)
    H_after: np.ndarray = field(repr=False)
    residual_before: float
    residual_after: float
    per_frf_before: np.ndarray = field(repr=False)
    per_frf_after: np.ndarray = field(repr=False)
    chi2_before: float
    chi2_after: float
    n_residuals: int
    singular_values: np.ndarray = field(repr=False)
    identifiable: bool
    success: bool
    message: str
    nfev: int

    def as_dict(self) -> dict[str, dict[str, float]]:
        """``name -> {"start", "value", "std"}``."""
        return {n: {"start": float(v0), "value": float(v), "std": float(s)}
                for n, v0, v, s in zip(self.names, self.values0, self.values, self.std)}


def _stack(z: np.ndarray) -> np.ndarray:
    return np.concatenate([z.real.ravel(), z.imag.ravel()])


def relative_misfit(H_model: np.ndarray, H_meas: np.ndarray, metric_weights: np.ndarray | None = None,
                    per_frf: bool = False) -> np.ndarray:
    """Relative misfit of a model to measured FRFs [-], on one scale for any model and data.

    Per FRF pair: e = sqrt(sum_f m |H_model - H|^2 / sum_f m |H|^2), the RMS error relative to
    the FRF's own RMS level (robust at anti-resonances, where a per-line ratio blows up);
    overall: the RMS of e over the pairs. 0.01 means the model is off by about 1 % of the
    measured response. ``metric_weights`` m (default 1) is usually the ordinary coherence,
    so lines that are mostly noise count little.

    Parameters
    ----------
    H_model, H_meas : ndarray, shape (nf,) or (nf, ny, nu)
    metric_weights : ndarray, optional, broadcastable to H_meas
    per_frf : bool
        Return the (ny, nu) array of e instead of the overall value.
    """
    H_meas = np.asarray(H_meas)
    m = np.ones(H_meas.shape) if metric_weights is None else np.broadcast_to(metric_weights, H_meas.shape)
    num = np.sum(m * np.abs(np.asarray(H_model) - H_meas) ** 2, axis=0)
    den = np.sum(m * np.abs(H_meas) ** 2, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.sqrt(np.where(den > 0, num / den, np.nan))
    if per_frf:
        return e
    return np.sqrt(np.nanmean(np.asarray(e) ** 2))


def fit_frf_model(H_meas: np.ndarray, model: ModelFn, x0: Sequence[float] | np.ndarray, *, names: Sequence[str],
                  weights: np.ndarray | None = None, jac: Callable[[np.ndarray], np.ndarray] | None = None,
                  bounds: tuple[Sequence[float], Sequence[float]] | None = None,
                  scale: Sequence[float] | np.ndarray | None = None, lines_per_observation: float = 1.0,
                  mask: np.ndarray | None = None, metric_weights: np.ndarray | None = None,
                  start: Sequence[float] | np.ndarray | None = None) -> FitResult:
    """Fit an FRF model to measured FRFs by weighted nonlinear least squares.

    Parameters
    ----------
    H_meas : ndarray, complex, shape (nf, ny, nu) (or (nf,) for one FRF)
        Measured FRFs on the lines to fit.
    model : callable
        ``model(x) -> H`` of the same shape, x the parameters in physical units.
    x0 : sequence of float
        Start values (physical units).
    names : sequence of str
        One name per parameter (for the result).
    weights : ndarray, optional
        Real weights broadcastable to H_meas (default 1 / |H_meas| per line: relative error).
    jac : callable, optional
        ``jac(x) -> dH/dx``, complex, shape (n_par,) + H.shape. Default: central differences
        of ``model`` with steps of 1e-6 of ``scale``.
    bounds : (lower, upper), optional
        Physical bounds per parameter.
    scale : sequence of float, optional
        Typical magnitude of each parameter (default |x0|, or 1 where x0 is 0); the solver
        works on x / scale so that all parameters are of order one.
    lines_per_observation : float
        Correlation length of the residuals in lines (1.5 for Welch/Hann estimates); the
        covariance is inflated by it because correlated lines are not independent data.
    mask : ndarray of bool, optional
        Broadcastable to H_meas; False excludes an element from the fit (e.g. poor coherence).
    metric_weights : ndarray, optional
        Weights m of the reported misfit :func:`relative_misfit` (e.g. the coherence); they do
        not change the fit.
    start : sequence of float, optional
        The values the result's *before* figures and ``values0`` refer to (default ``x0``): the
        solver may begin from a grid search's best point, the result is judged against the
        model the user started from.

    Returns
    -------
    FitResult
    """
    H_meas = np.asarray(H_meas)
    x0v = np.asarray(x0, float)
    names = tuple(names)
    if len(names) != x0v.size:
        raise ValueError(f"{len(names)} names for {x0v.size} parameters")
    if not np.all(np.isfinite(H_meas)):
        raise ValueError("measured FRFs contain non-finite values")
    if weights is None:
        mag = np.abs(H_meas)
        weights = 1.0 / np.maximum(mag, 1e-12 * max(float(mag.max()), 1e-300))
    w = np.broadcast_to(np.asarray(weights, float), H_meas.shape).copy()
    if mask is not None:
        w = np.where(np.broadcast_to(mask, H_meas.shape), w, 0.0)
    w[~np.isfinite(w)] = 0.0
    sc = np.asarray(scale, float) if scale is not None else np.where(x0v != 0, np.abs(x0v), 1.0)
    if bounds is None:
        lo, hi = np.full(x0v.size, -np.inf), np.full(x0v.size, np.inf)
    else:
        lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)

    def full_jac(x: np.ndarray) -> np.ndarray:
        if jac is not None:
            return np.asarray(jac(x))
        out = []
        for i in range(x.size):
            h = 1e-6 * sc[i]
            xp, xm = x.copy(), x.copy()
            xp[i] += h
            xm[i] -= h
            out.append((model(xp) - model(xm)) / (2 * h))
        return np.stack(out)

    def fun(t: np.ndarray) -> np.ndarray:
        return _stack(w * (model(t * sc) - H_meas))

    def dfun(t: np.ndarray) -> np.ndarray:
        dH = full_jac(t * sc) * w[None]  # (n_par, ...)
        return np.column_stack([_stack(d) for d in dH]) * sc[None, :]

    xs = x0v if start is None else np.asarray(start, float)
    if xs.shape != x0v.shape:
        raise ValueError(f"start has {xs.size} values for {x0v.size} parameters")
    H0 = model(xs)
    t0 = x0v / sc
    sol = scipy.optimize.least_squares(fun, t0, jac=dfun, bounds=(lo / sc, hi / sc), x_scale=1.0,
                                       method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
    x = sol.x * sc
    H1 = model(x)
    J_t = dfun(sol.x)  # scaled
    n_res = int(2 * np.count_nonzero(w))
    dof = max(n_res - x.size, 1)
    s2 = float(np.sum(sol.fun**2)) / dof
    U, sv, Vt = np.linalg.svd(J_t, full_matrices=False)
    identifiable = bool(sv.size and sv[-1] > 1e-8 * sv[0])
    sv_inv = np.where(sv > 1e-12 * (sv[0] if sv.size else 1.0), 1.0 / sv, 0.0)
    cov_t = (Vt.T * sv_inv**2) @ Vt * s2 * lines_per_observation
    cov = cov_t * np.outer(sc, sc)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = cov / np.outer(std, std)
    corr = np.nan_to_num(corr)
    np.fill_diagonal(corr, 1.0)
    mw = (w > 0).astype(float) * (1.0 if metric_weights is None else np.broadcast_to(metric_weights, H_meas.shape))
    # With w = 1 / sigma (sigma the complex std, E|dH|^2 = sigma^2) each real and imaginary
    # part has variance 1/2: twice the mean square is 1 for a right model.
    chi0 = 2.0 * float(np.sum(np.abs(w * (H0 - H_meas)) ** 2)) / dof
    chi1 = 2.0 * float(np.sum(np.abs(w * (H1 - H_meas)) ** 2)) / dof
    return FitResult(
        names=names, values=x, values0=xs, std=std, corr=corr, cov=cov, jacobian=J_t / sc[None, :],
        H_before=H0, H_after=H1,
        residual_before=float(relative_misfit(H0, H_meas, mw)), residual_after=float(relative_misfit(H1, H_meas, mw)),
        per_frf_before=relative_misfit(H0, H_meas, mw, per_frf=True),
        per_frf_after=relative_misfit(H1, H_meas, mw, per_frf=True),
        chi2_before=chi0, chi2_after=chi1, n_residuals=n_res, singular_values=sv, identifiable=identifiable,
        success=bool(sol.success), message=str(sol.message), nfev=int(sol.nfev),
    )


def frf_weights(frf: FrfEstimate, weights: str | np.ndarray | None = None) -> np.ndarray:
    """Weights for the response function method, shape like ``frf.H``.

    ``"coherence"`` (default): 1 / sigma_H, the standard deviation that the coherence and the
    number of averages give each line (Bendat & Piersol eq. 9.73), so the cost is a
    chi-square; falls back to ``"relative"`` where sigma_H is unknown or zero.
    ``"relative"``: 1 / |H| (relative error, every line alike). ``"uniform"``: 1.
    An array is used as given.
    """
    if weights is None:
        weights = "coherence"
    if not isinstance(weights, str):
        return np.broadcast_to(np.asarray(weights, float), frf.H.shape)
    mag = np.abs(frf.H)
    rel = 1.0 / np.maximum(mag, 1e-12 * max(float(mag.max()), 1e-300))
    if weights == "relative":
        return rel
    if weights == "uniform":
        return np.ones(frf.H.shape)
    if weights == "coherence":
        std = np.asarray(frf.H_std, float)
        if frf.H.shape[0] > NOISE_SMOOTHING_LINES:
            # The noise estimate of each line has few degrees of freedom; weights computed
            # from it line by line correlate with the errors they weight and bias the fit.
            # The noise spectrum is smooth, so average sigma^2 over neighbouring lines.
            std = np.sqrt(scipy.ndimage.uniform_filter1d(std**2, NOISE_SMOOTHING_LINES, axis=0, mode="nearest"))
        good = np.isfinite(std) & (std > 0)
        if not good.any():
            return rel
        w = np.zeros(frf.H.shape)
        w[good] = 1.0 / std[good]
        # Lines without a usable std (perfect coherence) get the largest weight seen.
        w[~good] = w[good].max()
        return w
    raise ValueError(f"unknown weights {weights!r}: use coherence, relative, uniform or an array")
