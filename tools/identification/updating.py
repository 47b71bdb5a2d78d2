"""Model updating of the table by the response function method (seed section 5).

:func:`update_parameters` fits the 16 FRFs u_j -> y_i of the 3-DOF model (eq. 20 / 39) to an
:class:`~avis.tools.identification.frf.FrfEstimate`: k, ka, Da by default, optionally m, J_xx,
J_yy and the centre of mass, with the generic fitter
:func:`avis.tools.identification.fitting.fit_frf_model` (re-exported here).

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
import scipy.optimize

from avis.plant import TableParameters, build_matrices, force_response, state_space
from avis.plant.sampled import sampled_frf as plant_sampled_frf

from avis.tools.identification.fitting import (  # noqa: F401  (re-exported)
    NOISE_SMOOTHING_LINES, FitResult, ModelFn, fit_frf_model, frf_weights, relative_misfit,
)
from avis.tools.identification.chain import best_offset
from avis.tools.identification.checks import failed_checks, require_enough_data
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
#: Bounds of a fitted timing offset [samples]: half a sample early (readings at the instant
#: the new command acts) to a sigma-delta converter's latency with margin.
OFFSET_BOUNDS = (-1.0, 16.0)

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


#: How a sensor reading is taken from the continuous signal over one sample interval
#: (identification's names; the diagnosis and avis.plant.sampled say ``integrating``).
SENSOR_SAMPLING = ("average", "point")
_ADC = {"average": "integrating", "integrating": "integrating", "point": "point"}


def sampled_frf(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, freqs_hz: np.ndarray,
                sample_rate_hz: float, sensor: str = "average", delay_s: float = 0.0) -> np.ndarray:
    """Exact FRF from recorded inputs to recorded readings of x' = A x + B u, s = C x + D u.

    The runtime's tick reads the sensors, then writes the forces, held until the next tick
    (zero-order hold, eq. 35 discretised exactly). ``sensor`` ``average`` (an integrating
    ADC, the simulated plant's way: G(jw) e^{-jwT} to O((wT)^2)) or ``point`` (sampled just
    before the new force acts); ``delay_s`` a timing offset between commands and readings.
    One implementation for identification, diagnosis and simulator:
    :func:`avis.plant.sampled.sampled_frf`.

    Returns
    -------
    ndarray, complex, shape (nf, n_out, n_in)
    """
    if sensor not in _ADC:
        raise ValueError(f"unknown sensor sampling {sensor!r}; known: {', '.join(SENSOR_SAMPLING)}")
    return plant_sampled_frf(A, B, C, D, freqs_hz, sample_rate_hz, delay_s=delay_s, adc=_ADC[sensor])


def table_frf(p: TableParameters, freqs_hz: np.ndarray, output_kind: str = "actuator_accel",
              sample_rate_hz: float | None = None, sensor: str = "average", delay_s: float = 0.0) -> np.ndarray:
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
    delay_s : float
        Timing offset between commands and readings [s] (sampled model only).
    """
    f = np.asarray(freqs_hz, float)
    if sample_rate_hz is None:
        if delay_s:
            raise ValueError("a timing offset needs the sampled model (FRFs from a recording)")
        return force_response(p, f, output_kind)
    ss = state_space(p)
    C, Dfull = ss.output(output_kind)
    return sampled_frf(ss.A, ss.B_u, C, Dfull[:, :4], f, sample_rate_hz, sensor, delay_s=delay_s)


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
    kept_start : bool
        The update made the misfit worse; the starting values are returned.
    timing_offset_samples, timing_offset_std : float
        Timing offset between commands and readings the model was read with [samples], and
        its standard deviation (0 when held).
    timing_offset_start : float
        The offset the fit started from and is judged against (the stated one).
    timing_offset_fitted : bool
        Whether the offset was fitted (``update_parameters(..., timing_offset="fit")``).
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
    kept_start: bool = False
    timing_offset_samples: float = 0.0
    timing_offset_std: float = 0.0
    timing_offset_start: float = 0.0
    timing_offset_fitted: bool = False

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
            "kept_start": self.kept_start,
            "timing_offset_samples": {"start": self.timing_offset_start, "value": self.timing_offset_samples,
                                      "std": self.timing_offset_std, "fitted": self.timing_offset_fitted},
            "failed_checks": failed_checks(self),
        }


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
                      min_coherence: float = 0.0, sensor: str = "average", leakage: bool | None = None,
                      timing_offset: float | str = 0.0) -> UpdateResult:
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
    timing_offset : float or ``"fit"``
        Timing offset between commands and readings [samples] (+ = readings later than the
        model assumes: converter latency; -0.5 = readings taken as the new command acts),
        held at this value, or ``"fit"``: fitted jointly with the parameters, from the best
        point of a fine grid (:func:`avis.tools.identification.chain.best_offset`), judged
        against the model with offset 0. In the default band a sensor's anti-aliasing
        low-pass is a delay too (its group delay); the fitted offset includes it.

    Returns
    -------
    UpdateResult
    """
    names = tuple(canonical_name(n) for n in names)
    if sensor not in _ADC:
        raise ValueError(f"unknown sensor sampling {sensor!r}; known: {', '.join(SENSOR_SAMPLING)}")
    if len(set(names)) != len(names):
        raise ValueError(f"parameter named twice in {names}")
    sel = frf.select(band_hz) if band_hz is not None else frf
    if sel.freqs_hz.size < 3:
        raise ValueError(f"only {sel.freqs_hz.size} lines in band {band_hz} Hz: nothing to fit")
    require_enough_data(sel, p0, band_hz)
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

    fit_offset = isinstance(timing_offset, str)
    if fit_offset and timing_offset != "fit":
        raise ValueError(f"timing_offset must be a number of samples or 'fit', got {timing_offset!r}")
    off0 = 0.0 if fit_offset else float(timing_offset)
    if not np.isfinite(off0):
        raise ValueError(f"timing_offset must be finite, got {timing_offset!r}")
    if (fit_offset or off0) and (fs is None or model is not None):
        raise ValueError("a timing offset needs the sampled table model (FRFs from a recording, no custom model)")

    def base(p: TableParameters, freqs: np.ndarray, offset: float = off0) -> np.ndarray:
        if model is not None:
            return model(p, freqs)
        return table_frf(p, freqs, kind, fs, sensor, delay_s=offset / fs if fs else 0.0)

    if leakage is None:
        leakage = sel.nperseg is not None and sel.sample_rate_hz is not None and not sel.line_spectrum
    n_par = len(names)

    def H_of(p: TableParameters, offset: float = off0) -> np.ndarray:
        def at(q: TableParameters, freqs: np.ndarray) -> np.ndarray:
            return base(q, freqs, offset)
        return (windowed(at, sel) if leakage else at)(p, f)

    def params_of(x: np.ndarray) -> TableParameters:
        return set_parameters(p0, dict(zip(names, x[:n_par])))

    x0 = np.array([get_parameter(p0, n) for n in names])
    jac = None
    if model is None and fs is None and not leakage:
        def jac(x: np.ndarray) -> np.ndarray:
            return table_frf_jacobian(params_of(x), names, f, kind)
    lo, hi, sc = [], [], []
    for n, v in zip(names, x0):
        if n in ("com_x", "com_y"):
            half = (p0.L1_m if n == "com_x" else p0.L2_m) / 2
            lo.append(-0.95 * half)
            hi.append(0.95 * half)
            sc.append(0.1 * half)
        else:
            lo.append(1e-3 * abs(v) if v > 0 else 0.0)
            hi.append(max(1e3 * abs(v), 1.0))
            sc.append(abs(v) or 1.0)
    w = frf_weights(sel, weights)
    mask = None
    if min_coherence > 0:
        mask = (sel.multiple_coherence >= min_coherence)[:, :, None]

    def model_of(x: np.ndarray) -> np.ndarray:
        return H_of(params_of(x), float(x[n_par]) if fit_offset else off0)

    start = None
    x_init = x0
    fit_names: tuple[str, ...] = names
    if fit_offset:
        # The offset's phase wraps at the top of the band for a few samples: start the local
        # fit from the best point of a fine grid (nominal parameters, offset profiled).
        wm = w if mask is None else np.where(np.broadcast_to(mask, w.shape), w, 0.0)
        o_grid, _ = best_offset(wm * sel.H, wm * H_of(p0, 0.0), f, fs)  # type: ignore[arg-type]
        # A point reading at a whole-sample offset sits on the jump of the held force's direct
        # term (the reading is the left limit, so the model is continuous from above only):
        # also try just above the whole sample next to the grid's point.
        tries = [o_grid] + ([float(np.round(o_grid)) + 1e-3] if abs(o_grid - np.round(o_grid)) < 0.1 else [])

        def chi_at(o: float) -> float:
            return float(np.sum(np.abs(wm * (H_of(p0, o) - sel.H)) ** 2))
        o_start = min(tries, key=chi_at)
        x_init, start = np.append(x0, o_start), np.append(x0, off0)
        fit_names = names + ("timing_offset_samples",)
        lo.append(OFFSET_BOUNDS[0])
        hi.append(OFFSET_BOUNDS[1])
        sc.append(1.0)

        def jac(x: np.ndarray) -> np.ndarray:
            # Central differences for the parameters, a forward one for the offset (the side on
            # which the point-sampled model is continuous at whole samples).
            cols = []
            for i in range(x.size):
                h = (1e-6 if i < n_par else 1e-4) * sc[i]
                xp = x.copy()
                xp[i] += h
                if i < n_par:
                    xm = x.copy()
                    xm[i] -= h
                    cols.append((model_of(xp) - model_of(xm)) / (2 * h))
                else:
                    cols.append((model_of(xp) - model_of(x)) / h)
            return np.stack(cols)
    res = fit_frf_model(sel.H, model_of, x_init, names=fit_names, weights=w, jac=jac,
                        bounds=(lo, hi), scale=sc, mask=mask, metric_weights=sel.coherence, start=start,
                        # Welch/Hann lines are correlated; a periodic estimate's lines are not.
                        lines_per_observation=HANN_ENBW_LINES if sel.sample_rate_hz is not None
                        and not sel.line_spectrum else 1.0)
    # Never worse than the start: an update that raises the misfit (on the fitted chi^2 or the
    # reported relative misfit) is not used; the start is kept and the result says so.
    kept = bool(res.chi2_after > res.chi2_before or res.residual_after > res.residual_before)
    xv = res.values0 if kept else res.values
    p1 = params_of(xv)
    off = float(xv[n_par]) if fit_offset else off0
    off_std = float(res.std[n_par]) if fit_offset and not kept else 0.0
    return UpdateResult(
        params=p1, params0=p0, names=names, values=dict(zip(names, map(float, xv[:n_par]))), kept_start=kept,
        std=dict(zip(names, map(float, res.std[:n_par]))), corr=res.corr[:n_par, :n_par],
        timing_offset_samples=off, timing_offset_std=off_std, timing_offset_start=off0,
        timing_offset_fitted=fit_offset,
        residual_before=res.residual_before, residual_after=res.residual_before if kept else res.residual_after,
        per_frf_before=res.per_frf_before, per_frf_after=res.per_frf_before if kept else res.per_frf_after,
        chi2_before=res.chi2_before, chi2_after=res.chi2_before if kept else res.chi2_after,
        freqs_hz=f, H_measured=sel.H, H_before=res.H_before, H_after=res.H_before if kept else res.H_after,
        jacobian=res.jacobian, fit=res,
    )
