"""Model updating by the response function method (seed section 5) and the generic fitter.

Two layers:

* :func:`fit_frf_model` -- generic weighted nonlinear least squares of any FRF model
  H(theta) to measured FRFs (scipy.optimize.least_squares with a Jacobian), returning the
  estimate, its standard deviations and correlations from the Jacobian scaled by the residual
  variance, and the fit before/after per FRF. The rigs (:mod:`avis.tools.identification.rigs`) and the
  diagnosis reuse it with their own models.
* :func:`update_parameters` -- the seed's updating of the table: the 16 FRFs u_j -> y_i of
  the 3-DOF model (eq. 20 / 39) against an :class:`~avis.tools.identification.frf.FrfEstimate`, parameters
  k, ka, Da by default and optionally m, J_xx, J_yy and the centre of mass.

Residual (response function method, Ewins ch. 5): r = w (H_model - H_measured) on every line
of the band and every FRF pair, real and imaginary parts stacked. The default weight is
w = 1 / sigma_H, sigma_H from the coherence and the number of averages
(:class:`~avis.tools.identification.frf.FrfEstimate`), so the cost is a chi-square and lines with poor
coherence count little.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np
import scipy.linalg
import scipy.ndimage
import scipy.optimize

from avis.plant import TableParameters, build_matrices, force_response, state_space

from avis.tools.identification.frf import FrfEstimate, leakage_kernel

#: Short updating names -> TableParameters fields. ``k`` scales all four springs together
#: (keeping the ratios the working-point law gave an off-centre payload).
PARAMETER_NAMES: dict[str, str] = {
    "k": "spring_stiffness_N_per_m",
    "ka": "actuator_stiffness_N_per_m",
    "Da": "actuator_damping_Ns_per_m",
    "m": "mass_kg",
    "Jxx": "inertia_xx_kgm2",
    "Jyy": "inertia_yy_kgm2",
    "com_x": "com_x_m",
    "com_y": "com_y_m",
}
_ALIASES = {v: k for k, v in PARAMETER_NAMES.items()} | {"mass": "m", "D_a": "Da", "k_a": "ka"}
#: Hann window: equivalent noise bandwidth in lines; neighbouring lines of a Welch estimate
#: are correlated, so N lines carry about N / 1.5 independent observations.
HANN_ENBW_LINES = 1.5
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


def fit_frf_model(H_meas: np.ndarray, model: ModelFn, x0: Sequence[float], *, names: Sequence[str],
                  weights: np.ndarray | None = None, jac: Callable[[np.ndarray], np.ndarray] | None = None,
                  bounds: tuple[Sequence[float], Sequence[float]] | None = None,
                  scale: Sequence[float] | None = None, lines_per_observation: float = 1.0,
                  mask: np.ndarray | None = None, metric_weights: np.ndarray | None = None) -> FitResult:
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

    Returns
    -------
    FitResult
    """
    H_meas = np.asarray(H_meas)
    x0 = np.asarray(x0, float)
    names = tuple(names)
    if len(names) != x0.size:
        raise ValueError(f"{len(names)} names for {x0.size} parameters")
    if not np.all(np.isfinite(H_meas)):
        raise ValueError("measured FRFs contain non-finite values")
    if weights is None:
        mag = np.abs(H_meas)
        weights = 1.0 / np.maximum(mag, 1e-12 * max(float(mag.max()), 1e-300))
    w = np.broadcast_to(np.asarray(weights, float), H_meas.shape).copy()
    if mask is not None:
        w = np.where(np.broadcast_to(mask, H_meas.shape), w, 0.0)
    w[~np.isfinite(w)] = 0.0
    sc = np.asarray(scale, float) if scale is not None else np.where(x0 != 0, np.abs(x0), 1.0)
    if bounds is None:
        lo, hi = np.full(x0.size, -np.inf), np.full(x0.size, np.inf)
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

    H0 = model(x0)
    t0 = x0 / sc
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
        names=names, values=x, values0=x0, std=std, corr=corr, cov=cov, jacobian=J_t / sc[None, :],
        H_before=H0, H_after=H1,
        residual_before=float(relative_misfit(H0, H_meas, mw)), residual_after=float(relative_misfit(H1, H_meas, mw)),
        per_frf_before=relative_misfit(H0, H_meas, mw, per_frf=True),
        per_frf_after=relative_misfit(H1, H_meas, mw, per_frf=True),
        chi2_before=chi0, chi2_after=chi1, n_residuals=n_res, singular_values=sv, identifiable=identifiable,
        success=bool(sol.success), message=str(sol.message), nfev=int(sol.nfev),
    )


# --------------------------------------------------------------------------------------------
# The table's FRF model
# --------------------------------------------------------------------------------------------

def canonical_name(name: str) -> str:
    """Short updating name for a short name, a TableParameters field or an alias."""
    if name in PARAMETER_NAMES:
        return name
    if name in _ALIASES:
        return _ALIASES[name]
    raise ValueError(f"unknown updating parameter {name!r}; known: {', '.join(PARAMETER_NAMES)}")


def get_parameter(p: TableParameters, name: str) -> float:
    """Value of one updating parameter (``k`` is the mean spring stiffness)."""
    name = canonical_name(name)
    if name == "k":
        return p.mean_spring_stiffness_N_per_m
    return float(getattr(p, PARAMETER_NAMES[name]))


def set_parameters(p: TableParameters, values: Mapping[str, float]) -> TableParameters:
    """A copy of ``p`` with updating parameters changed; ``k`` scales the four springs together."""
    changes: dict[str, object] = {}
    for name, v in values.items():
        name = canonical_name(name)
        if name == "k":
            changes["spring_stiffness_N_per_m"] = tuple(p.springs_N_per_m * (float(v) / p.mean_spring_stiffness_N_per_m))
        else:
            changes[PARAMETER_NAMES[name]] = float(v)
    return p.with_(**changes)


def _output_map(m, output_kind: str) -> tuple[np.ndarray, bool]:
    where, _, kind = output_kind.partition("_")
    maps = {"actuator": m.T_actuator, "spring": m.T_spring, "generalized": np.eye(3)}
    if where not in maps or kind not in ("accel", "disp"):
        raise ValueError(f"unknown output kind {output_kind!r}")
    return maps[where], kind == "accel"


#: How a sensor reading is taken from the continuous signal over one sample interval.
SENSOR_SAMPLING = ("average", "point")


def sampled_frf(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, freqs_hz: np.ndarray,
                sample_rate_hz: float, sensor: str = "average") -> np.ndarray:
    """Exact FRF from recorded inputs to recorded readings of x' = A x + B u, s = C x + D u.

    The runtime's tick reads the sensors, then writes the forces, which are held until the next
    tick (zero-order hold, eq. 35 discretised exactly: Phi = e^{AT}, Gamma = int e^{At} dt B).
    Row n of a recording holds u[n] and the reading y[n] taken at t_n, so a reading never
    contains the force computed from it:

    * ``average`` (an integrating ADC: the mean of s over [t_n-1, t_n), a boxcar anti-alias
      filter): y[n] = (C (Phi1 x[n-1] + Gamma1 u[n-1]) + D T u[n-1]) / T with
      Phi1 = int_0^T e^{At} dt and Gamma1 = int_0^T int_0^t e^{As} ds dt B, so
      H(z) = z^-1 (C Phi1 (zI - Phi)^-1 Gamma / T + C Gamma1 / T + D); this is G(jw) e^{-jwT}
      to O((wT)^2) (the simulated plant, avis.drivers.sim, samples this way);
    * ``point`` (a sample-and-hold at t_n, just before the new force acts):
      H(z) = C (zI - Phi)^-1 Gamma + D z^-1.

    Returns
    -------
    ndarray, complex, shape (nf, n_out, n_in)
    """
    if sensor not in SENSOR_SAMPLING:
        raise ValueError(f"unknown sensor sampling {sensor!r}; known: {', '.join(SENSOR_SAMPLING)}")
    f = np.asarray(freqs_hz, float)
    T = 1.0 / sample_rate_hz
    z = np.exp(2j * np.pi * f * T)
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) < 1e10:
        # Modal form (A = V diag(lam) V^-1): Phi = V e^{lam T} V^-1, Gamma = V g1 V^-1 B,
        # Phi1 = V g1 V^-1, Gamma1 = V g2 V^-1 B with g1 = (e^{lam T} - 1) / lam and
        # g2 = (e^{lam T} - 1 - lam T) / lam^2 (series near lam = 0). One 6x6 eigenproblem
        # instead of a matrix exponential per call: the fit evaluates this many times.
        x = lam * T
        small = np.abs(x) < 1e-4
        xs = np.where(small, 1.0, x)
        e = np.exp(x)
        g1 = np.where(small, T * (1 + x / 2 + x**2 / 6), T * np.expm1(xs) / xs)
        g2 = np.where(small, T**2 * (0.5 + x / 6 + x**2 / 24), T**2 * (np.expm1(xs) - xs) / xs**2)
        Bm = np.linalg.solve(V, B)
        Cm = C @ V
        res = 1.0 / (z[:, None] - e[None, :])
        if sensor == "point":
            H = np.einsum("ik,fk,kj->fij", Cm, res * g1, Bm)
            return H + D[None, :, :] / z[:, None, None]
        H = np.einsum("ik,fk,kj->fij", Cm, res * g1**2 / T, Bm) + (Cm @ (g2[:, None] * Bm) / T + D)[None]
        return H / z[:, None, None]
    n, m = A.shape[0], B.shape[1]
    # Defective A: one matrix exponential gives Phi, Gamma and their integrals (states
    # [x, u, xi] with u' = 0, held, and xi' = x).
    F = np.zeros((2 * n + m, 2 * n + m))
    F[:n, :n], F[:n, n:n + m], F[n + m:, :n] = A, B, np.eye(n)
    E = scipy.linalg.expm(F * T)
    Phi, Gam = E[:n, :n], E[:n, n:n + m]
    Phi1, Gam1 = E[n + m:, :n], E[n + m:, n:n + m]
    # Phi is defective too: a batched solve per line instead of its eigenbasis.
    X = np.linalg.solve(z[:, None, None] * np.eye(n) - Phi[None], np.broadcast_to(Gam.astype(complex), (z.size, n, m)))
    if sensor == "point":
        return C @ X + D[None, :, :] / z[:, None, None]
    return (C @ Phi1 @ X / T + (C @ Gam1 / T + D)[None, :, :]) / z[:, None, None]


def table_frf(p: TableParameters, freqs_hz: np.ndarray, output_kind: str = "actuator_accel",
              sample_rate_hz: float | None = None, sensor: str = "average") -> np.ndarray:
    """FRFs u_j -> output_i of the table model, shape (nf, 4, 4).

    Parameters
    ----------
    p : TableParameters
    freqs_hz : ndarray
    output_kind : str
        ``actuator_accel`` (G_sys, eq. 39), ``spring_disp`` (G, eq. 34), ``spring_accel`` or
        ``actuator_disp``.
    sample_rate_hz : float, optional
        None: the continuous model (:func:`avis.plant.force_response`), right for analyser
        data. Given: what a runtime recording sees (:func:`sampled_frf` of eq. 35 with
        seed-notes item 1 applied).
    sensor : str
        How the readings are sampled, ``average`` (default) or ``point`` (:func:`sampled_frf`).
    """
    f = np.asarray(freqs_hz, float)
    if sample_rate_hz is None:
        return force_response(p, f, output_kind)
    ss = state_space(p)
    C, Dfull = ss.output(output_kind)
    return sampled_frf(ss.A, ss.B_u, C, Dfull[:, :4], f, sample_rate_hz, sensor)


def table_frf_jacobian(p: TableParameters, names: Sequence[str], freqs_hz: np.ndarray,
                       output_kind: str = "actuator_accel") -> np.ndarray:
    """dH/d(parameter) of the continuous model, complex, shape (n_par, nf, 4, 4).

    H = T Z^-1 Fu (times s^2 for accelerations) with Z = s^2 M + s D + K, so
    dH = -T Z^-1 dZ Z^-1 Fu. M, D, K depend linearly on k, ka, Da, m, J and quadratically
    on the centre of mass (eq. 21 with the offset), so central differences of the matrices
    are exact; Fu and the output maps depend on the geometry only.
    """
    f = np.asarray(freqs_hz, float)
    s = 2j * np.pi * f
    m0 = build_matrices(p)
    Tout, accel = _output_map(m0, output_kind)
    Z = s[:, None, None] ** 2 * m0.M + s[:, None, None] * m0.D + m0.K
    Zinv = np.linalg.inv(Z)
    left = np.einsum("ik,fkl->fil", Tout, Zinv)  # T Z^-1
    right = Zinv @ m0.Fu  # Z^-1 Fu
    out = []
    for name in names:
        v = get_parameter(p, name)
        h = 1e-4 * (abs(v) if v != 0 else 0.01)
        mp = build_matrices(set_parameters(p, {name: v + h}))
        mm = build_matrices(set_parameters(p, {name: v - h}))
        dM, dD, dK = ((a - b) / (2 * h) for a, b in ((mp.M, mm.M), (mp.D, mm.D), (mp.K, mm.K)))
        dZ = s[:, None, None] ** 2 * dM + s[:, None, None] * dD + dK
        dH = -left @ dZ @ right
        if accel:
            dH = (s**2)[:, None, None] * dH
        out.append(dH)
    return np.stack(out)


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of :func:`update_parameters`.

    Attributes
    ----------
    params, params0 : TableParameters
        Updated and starting parameters.
    names : tuple of str
        Updated parameters (short names, :data:`PARAMETER_NAMES`).
    values, std : dict
        ``name -> value`` and ``name -> standard deviation`` in SI units.
    corr : ndarray, shape (n_par, n_par)
        Correlation matrix, order of ``names``.
    residual_before, residual_after : float
        Coherence-weighted relative misfit over all 16 FRFs [-] (:func:`relative_misfit`).
    per_frf_before, per_frf_after : ndarray, shape (ny, nu)
        The same per FRF pair u_j -> y_i.
    chi2_before, chi2_after : float
    freqs_hz : ndarray
        The lines used.
    H_measured, H_before, H_after : ndarray, shape (nf, ny, nu)
        Measured, starting-model and updated-model FRFs on those lines.
    jacobian : ndarray
        d residual / d parameter at the solution.
    fit : FitResult
        Everything the generic fitter returned.
    """

    params: TableParameters
    params0: TableParameters
    names: tuple[str, ...]
    values: dict[str, float]
    std: dict[str, float]
    corr: np.ndarray
    residual_before: float
    residual_after: float
    per_frf_before: np.ndarray
    per_frf_after: np.ndarray
    chi2_before: float
    chi2_after: float
    freqs_hz: np.ndarray = field(repr=False)
    H_measured: np.ndarray = field(repr=False)
    H_before: np.ndarray = field(repr=False)
    H_after: np.ndarray = field(repr=False)
    jacobian: np.ndarray = field(repr=False)
    fit: FitResult = field(repr=False)

    @property
    def values0(self) -> dict[str, float]:
        return {n: get_parameter(self.params0, n) for n in self.names}

    def summary(self) -> dict:
        """JSON-ready dictionary: parameters (start, updated, std, field), correlation, residuals."""
        return {
            "parameters": {n: {"field": PARAMETER_NAMES[n], "start": self.values0[n], "updated": self.values[n],
                               "std": self.std[n]} for n in self.names},
            "correlation": {"names": list(self.names), "matrix": self.corr.tolist()},
            "residual": {"before": self.residual_before, "after": self.residual_after,
                         "chi2_before": self.chi2_before, "chi2_after": self.chi2_after,
                         "per_frf_before": self.per_frf_before.tolist(), "per_frf_after": self.per_frf_after.tolist(),
                         "metric": "RMS over the FRFs of each FRF's coherence-weighted RMS error relative to its RMS level"},
            "band_hz": [float(self.freqs_hz[0]), float(self.freqs_hz[-1])],
            "n_lines": int(self.freqs_hz.size),
            "converged": self.fit.success,
            "identifiable": self.fit.identifiable,
        }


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


def windowed(model: Callable[[TableParameters, np.ndarray], np.ndarray], frf: FrfEstimate,
             oversample: int = 2, half_width_lines: int = 2) -> Callable[[TableParameters, np.ndarray], np.ndarray]:
    """``model(p, f)`` convolved with the leakage kernel of ``frf``'s Welch estimate.

    What the estimator would measure from a plant that is exactly ``model`` under a flat input
    spectrum (:func:`avis.tools.identification.frf.leakage_kernel`); the diagnosis compares its extended
    models the same way.
    """
    if frf.nperseg is None or frf.sample_rate_hz is None:
        raise ValueError("the FRFs do not say their Welch segment length; no leakage kernel")
    nu, K = leakage_kernel(frf.nperseg, frf.sample_rate_hz, frf.window, oversample, half_width_lines)

    def smeared(p: TableParameters, freqs: np.ndarray) -> np.ndarray:
        freqs = np.asarray(freqs, float)
        H = model(p, (freqs[:, None] + nu[None, :]).ravel())
        H = H.reshape((freqs.size, nu.size) + H.shape[1:])
        return np.einsum("fk...,k->f...", H, K)

    return smeared


def update_parameters(frf: FrfEstimate, p0: TableParameters, names: Sequence[str] = ("k", "ka", "Da"),
                      model: Callable[[TableParameters, np.ndarray], np.ndarray] | None = None,
                      band_hz: tuple[float, float] | None = (1.0, 100.0),
                      weights: str | np.ndarray | None = None, sampling: str = "auto",
                      min_coherence: float = 0.0, sensor: str = "average", leakage: bool | None = None) -> UpdateResult:
    """Update table parameters to measured FRFs (response function method, seed section 5).

    Parameters
    ----------
    frf : FrfEstimate
        Measured FRFs u_j -> y_i (4 x 4); ``frf.output_kind`` says which model output they are.
    p0 : TableParameters
        Starting parameters (the nominal payload configuration).
    names : sequence of str
        Parameters to update: ``k``, ``ka``, ``Da`` (default), and any of ``m``, ``Jxx``,
        ``Jyy``, ``com_x``, ``com_y``.
    model : callable, optional
        ``model(p, freqs_hz) -> H`` (nf, ny, nu) to fit an extended model (the diagnosis adds
        physics this way). Default :func:`table_frf` for ``frf.output_kind``.
    band_hz : (float, float) or None
        Lines to fit (default 1-100 Hz: the three rigid-body modes at 9-13 Hz, the stiffness
        line below and the mass line above them).
    weights : str or ndarray, optional
        See :func:`frf_weights` (default ``coherence``).
    sampling : str
        ``auto``: the sampled-data model (:func:`table_frf` with the sample rate) when the FRFs
        come from a recording, the continuous one for analyser / UFF data. ``continuous`` or
        ``zoh`` to force one.
    min_coherence : float
        Lines whose multiple coherence is below this are left out.
    sensor : str
        How the recording's readings were sampled, for the sampled-data model: ``average``
        (integrating ADC, the simulated plant's way, default) or ``point``.
    leakage : bool, optional
        Compare the data with the model convolved with the Welch window's kernel
        (:func:`avis.tools.identification.frf.leakage_kernel`, :func:`windowed`), which removes the
        resolution bias of the lightly damped modes (about +0.3 % on Da otherwise). Default:
        when the FRFs say their segment length (estimates from recordings) and the excitation
        was not a line spectrum (a multisine periodic in the segment has no leakage).

    Returns
    -------
    UpdateResult
    """
    names = tuple(canonical_name(n) for n in names)
    if sensor not in SENSOR_SAMPLING:
        raise ValueError(f"unknown sensor sampling {sensor!r}; known: {', '.join(SENSOR_SAMPLING)}")
    if len(set(names)) != len(names):
        raise ValueError(f"parameter named twice in {names}")
    sel = frf.select(band_hz) if band_hz is not None else frf
    if sel.freqs_hz.size < 3:
        raise ValueError(f"only {sel.freqs_hz.size} lines in band {band_hz} Hz: nothing to fit")
    fs = None
    if sampling == "auto":
        fs = sel.sample_rate_hz
    elif sampling == "zoh":
        if sel.sample_rate_hz is None:
            raise ValueError("sampling='zoh' needs FRFs from a recording (sample rate known)")
        fs = sel.sample_rate_hz
    elif sampling != "continuous":
        raise ValueError(f"unknown sampling {sampling!r}: auto, continuous or zoh")
    f = sel.freqs_hz
    kind = sel.output_kind

    def base(p: TableParameters, freqs: np.ndarray) -> np.ndarray:
        return model(p, freqs) if model is not None else table_frf(p, freqs, kind, fs, sensor)

    if leakage is None:
        leakage = sel.nperseg is not None and sel.sample_rate_hz is not None and not sel.line_spectrum
    smeared = windowed(base, sel) if leakage else base

    def H_of(p: TableParameters) -> np.ndarray:
        return smeared(p, f)

    def params_of(x: np.ndarray) -> TableParameters:
        return set_parameters(p0, dict(zip(names, x)))

    x0 = np.array([get_parameter(p0, n) for n in names])
    jac = None
    if model is None and fs is None and not leakage:
        def jac(x: np.ndarray) -> np.ndarray:
            return table_frf_jacobian(params_of(x), names, f, kind)
    lo, hi, sc = [], [], []
    for n, v in zip(names, x0):
        if n in ("com_x", "com_y"):
            half = (p0.L1_m if n == "com_x" else p0.L2_m) / 2
            lo.append(-0.95 * half), hi.append(0.95 * half), sc.append(0.1 * half)
        else:
            lo.append(1e-3 * abs(v) if v > 0 else 0.0), hi.append(max(1e3 * abs(v), 1.0)), sc.append(abs(v) or 1.0)
    w = frf_weights(sel, weights)
    mask = None
    if min_coherence > 0:
        mask = (sel.multiple_coherence >= min_coherence)[:, :, None]
    res = fit_frf_model(sel.H, lambda x: H_of(params_of(x)), x0, names=names, weights=w, jac=jac,
                        bounds=(lo, hi), scale=sc, mask=mask, metric_weights=sel.coherence,
                        # Welch/Hann lines are correlated; a periodic estimate's lines are not.
                        lines_per_observation=HANN_ENBW_LINES if sel.sample_rate_hz is not None
                        and not sel.line_spectrum else 1.0)
    p1 = params_of(res.values)
    return UpdateResult(
        params=p1, params0=p0, names=names, values=dict(zip(names, map(float, res.values))),
        std=dict(zip(names, map(float, res.std))), corr=res.corr,
        residual_before=res.residual_before, residual_after=res.residual_after,
        per_frf_before=res.per_frf_before, per_frf_after=res.per_frf_after,
        chi2_before=res.chi2_before, chi2_after=res.chi2_after,
        freqs_hz=f, H_measured=sel.H, H_before=res.H_before, H_after=res.H_after, jacobian=res.jacobian, fit=res,
    )
