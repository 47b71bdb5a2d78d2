"""Fitting candidate models to the measured FRFs and judging them on held-out data.

A *candidate* is the nominal table with some layer-1 parameters free (k, ka, Da, optionally m,
Jxx, Jyy) plus zero or more effects of :mod:`avis.tools.diagnosis.effects`. Every candidate is
fitted by weighted nonlinear least squares (scipy.optimize.least_squares) to the whitened
complex residual e = A (H_meas - H_model) B of :mod:`avis.tools.diagnosis.data`, whose entries have
unit variance when the model is right, so chi^2 = sum |e|^2 is on the noise floor's scale.

Judgement is on data not used for the fit: each level segment's two time halves have
independent noise; a candidate is fitted on one half and its chi^2 is evaluated on the other
(and vice versa). Extra parameters are further penalised (BIC, ln N per parameter), and an
effect is accepted only when the held-out improvement is significant. Two candidates whose
held-out chi^2 differ by less than the noise of that difference (2 x 2 ||m1 - m2|| for
whitened model predictions m1, m2) are reported as indistinguishable.

Candidates are ranked first by a score test (the first-order chi^2 reduction each effect
would bring, from one Jacobian at its null value), and only the most promising are fitted;
this keeps a whole diagnosis of a 60 s recording within seconds.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np
import scipy.optimize

from avis.plant import TableParameters
from avis.plant.measurement import MeasurementChain

from avis.tools.diagnosis.candidates import (  # noqa: F401  (re-exported)
    Candidate, Fit, _projected_reduction, all_single_effects, param_prefix,
)
from avis.tools.diagnosis.data import FrfData
from avis.plant.effects import EFFECTS as CATALOGUE
from avis.tools.diagnosis.effects import FIT_MODELS, EffectInstance, Geometry, base_values, frf
from avis.tools.identification.frf import leakage_kernel
from avis.tools.identification.updating import HANN_ENBW_LINES

BASE_SET = ("k", "ka", "Da")
MASS_SET = ("m", "Jxx", "Jyy")
#: Lines below this get the leakage kernel (the rigid-body modes and their skirts).
KERNEL_BELOW_HZ = 45.0
#: Typical relative change of the layer-1 parameters, for the optimiser's scaling.
BASE_SCALE = 0.01


class Problem:
    """The data of one diagnosis and the machinery to evaluate candidate models against it."""

    def __init__(self, data: FrfData, table: TableParameters, kernel_oversample: int = 6):
        self.data = data
        self.table = table
        #: The measurement chain the model is read through (layer 0 of the diagnosis fits it).
        self.chain = MeasurementChain(adc=data.adc)
        self.geometry = Geometry.of(table)
        self.nominal = base_values(table)
        self.f = data.freqs_hz
        self.df = float(self.f[1] - self.f[0])
        nu, c = leakage_kernel(data.nperseg, data.sample_rate_hz, "hann", kernel_oversample, 2.5)  # offsets [Hz]
        self.k_nu, self.k_c = nu, c
        self.low = np.flatnonzero(self.f < KERNEL_BELOW_HZ)
        # Whitened measured FRFs, A H B, computed once (shape (L, 2, nf, 4, 4)).
        self.AHB = data.A @ data.H @ data.B
        self.signal = float(np.sum(np.abs(self.AHB) ** 2))
        self.n_lines = self.f.size
        self.penalty = math.log(2.0 * self.AHB.size)
        self.evaluations = 0
        # vec(A X B) = (A kron B^T) vec(X) (row-major vec): the model enters the whitened
        # residual linearly, line by line, so each fit set compresses to a 16 x 16 triangle.
        L, _, nf = self.AHB.shape[:3]
        self.K = np.einsum("lhfik,lhfjm->lhfijkm", data.A, np.swapaxes(data.B, -1, -2)).reshape(L, 2, nf, 16, 16)
        self.y = self.AHB.reshape(L, 2, nf, 16)
        self._compressed: dict = {}

    # ---- model -------------------------------------------------------------------------
    def _kernel_lines(self, effects: Sequence[EffectInstance]) -> np.ndarray:
        idx = [self.low]
        for e in effects:
            band = CATALOGUE[e.name].kernel_band(e.values, self.df)
            if band is not None:  # a sharp resonance of the effect (plate_flex)
                fr, half = band
                idx.append(np.flatnonzero(np.abs(self.f - fr) < half))
        return np.unique(np.concatenate(idx))

    def _advance(self, grid: np.ndarray) -> np.ndarray:
        """e^{+j w K T} on the frequency grid for the readings' realignment K."""
        return np.exp(2j * np.pi * grid * (self.data.aligned_samples / self.data.sample_rate_hz))

    def model(self, base: dict[str, float], effects: Sequence[EffectInstance]) -> np.ndarray:
        """Expected H1 of a model at the lines, leakage included, shape (L or 1, nf, 4, 4)."""
        self.evaluations += 1
        kl = self._kernel_lines(effects)
        fk = (self.f[kl][:, None] + self.k_nu[None, :]).ravel()
        grid = np.concatenate([self.f, fk])
        H = frf(self.table, base, effects, grid, self.data.levels, self.geometry, self.data.sample_rate_hz,
                chain=self.chain)
        if self.data.aligned_samples:  # the readings were advanced by K samples (FrfData.aligned_samples)
            H = H * self._advance(grid)[None, :, None, None]
        out = H[:, : self.n_lines].copy()
        Hk = H[:, self.n_lines:].reshape(H.shape[0], kl.size, self.k_nu.size, 4, 4)
        out[:, kl] = np.einsum("lfmij,m->lfij", Hk, self.k_c)
        return out

    def whitened(self, Hm: np.ndarray, halves: Sequence[int]) -> np.ndarray:
        """e = A (H_meas - H_model) B on the chosen halves, shape (L, len(halves), nf, 4, 4)."""
        h = list(halves)
        Hm5 = Hm[:, None] if Hm.shape[0] == self.data.n_levels else Hm[None]
        if Hm5.ndim == 4:
            Hm5 = Hm5[:, None]
        return self.AHB[:, h] - self.data.A[:, h] @ Hm5 @ self.data.B[:, h]

    def compressed(self, halves: Sequence[int], pooled: bool) -> tuple[np.ndarray, np.ndarray, float]:
        """(R, Q^H y, c) per group and line with ||y - K h||^2 = c + ||Q^H y - R h||^2.

        ``pooled``: one model FRF for every level (linear candidates), else one per level.
        Groups: shape (1 or L, nf, ...).
        """
        key = (tuple(halves), pooled)
        if key not in self._compressed:
            K = self.K[:, list(halves)]  # (L, H, nf, 16, 16)
            y = self.y[:, list(halves)]
            L, Hh, nf = K.shape[:3]
            if pooled:
                Ks = np.moveaxis(K, 2, 0).reshape(1, nf, L * Hh * 16, 16)
                ys = np.moveaxis(y, 2, 0).reshape(1, nf, L * Hh * 16)
            else:
                Ks = np.moveaxis(K, 2, 1).reshape(L, nf, Hh * 16, 16)
                ys = np.moveaxis(y, 2, 1).reshape(L, nf, Hh * 16)
            Q, R = np.linalg.qr(Ks)
            qy = np.einsum("gfab,gfa->gfb", Q.conj(), ys)
            c = float(np.sum(np.abs(ys) ** 2) - np.sum(np.abs(qy) ** 2))
            self._compressed[key] = (R, qy, max(c, 0.0))
        return self._compressed[key]

    def compressed_residual(self, Hm: np.ndarray, halves: Sequence[int],
                            pooled: bool | None = None) -> tuple[np.ndarray, float]:
        """Complex residual Q^H y - R vec(H_model) (shape (G, nf, 16)) and the constant c.

        ``pooled`` None: pooled over levels when the model is the same at every level.
        """
        if pooled is None:
            pooled = Hm.shape[0] == 1
        if not pooled and Hm.shape[0] == 1:
            Hm = np.broadcast_to(Hm, (self.data.n_levels,) + Hm.shape[1:])
        R, qy, c = self.compressed(halves, pooled)
        h = Hm.reshape(Hm.shape[0], Hm.shape[1], 16)
        return qy - np.einsum("gfab,gfb->gfa", R, h), c

    def chi2(self, Hm: np.ndarray, halves: Sequence[int] = (0, 1)) -> float:
        """sum |e|^2 * 2 (real and imaginary parts each of unit variance)."""
        r, c = self.compressed_residual(Hm, halves)
        return 2.0 * (c + float(np.sum(np.abs(r) ** 2)))

    def distance2(self, H1: np.ndarray, H2: np.ndarray) -> float:
        """Whitened squared distance (real stacking) between two models' predictions, all data."""
        r1, _ = self.compressed_residual(H1, (0, 1), pooled=False)
        r2, _ = self.compressed_residual(H2, (0, 1), pooled=False)
        return 2.0 * float(np.sum(np.abs(r1 - r2) ** 2))

    def relative(self, chi2: float) -> float:
        """chi^2 as the SNR-weighted relative rms FRF error (the report's residual scale)."""
        return math.sqrt(0.5 * chi2 / self.signal)

    @property
    def noise_floor(self) -> float:
        """The residual scale's value for a model that is exactly right (E chi^2 = n)."""
        return math.sqrt(0.5 * 2.0 * self.AHB.size / self.signal)

    # ---- parameter vectors ---------------------------------------------------------------
    def layout(self, cand: Candidate) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
        """Names, scales, lower and upper bounds of a candidate's variables."""
        names, sc, lo, hi = [], [], [], []
        for k in cand.base:
            names.append(k); sc.append(BASE_SCALE); lo.append(-1.0); hi.append(1.0)  # log ratio
        for n, ch in cand.effects:
            for ps in FIT_MODELS[n].params:
                names.append(param_prefix(n, ch) + ps.key)
                sc.append(ps.scale); lo.append(ps.lower); hi.append(ps.upper)
        return names, np.array(sc), np.array(lo), np.array(hi)

    def unpack(self, cand: Candidate, v: np.ndarray, base0: dict[str, float]) -> tuple[dict[str, float], list[EffectInstance]]:
        """Physical values from the variables v (base keys: log ratio to base0)."""
        base = dict(base0)
        i = 0
        for k in cand.base:
            base[k] = base0[k] * math.exp(v[i]); i += 1
        effs = []
        for n, ch in cand.effects:
            vals = {}
            for ps in FIT_MODELS[n].params:
                vals[ps.key] = float(v[i]); i += 1
            effs.append(EffectInstance(n, ch, vals))
        return base, effs

    def residual_fn(self, cand: Candidate, base0: dict[str, float], halves: Sequence[int],
                    pooled: bool | None = None) -> Callable:
        def fun(v: np.ndarray) -> np.ndarray:
            base, effs = self.unpack(cand, v, base0)
            e, _ = self.compressed_residual(self.model(base, effs), halves, pooled)
            out = math.sqrt(2.0) * np.concatenate([e.real.ravel(), e.imag.ravel()])
            # A model that blows up (a pole on the unit circle) is simply very wrong.
            return np.nan_to_num(out, nan=1e8, posinf=1e8, neginf=-1e8)
        return fun

    # ---- fitting -------------------------------------------------------------------------
    def fit(self, cand: Candidate, v0: np.ndarray, base0: dict[str, float], halves: Sequence[int] = (0, 1),
            max_nfev: int = 15) -> tuple[np.ndarray, float, np.ndarray]:
        """Least squares from v0; returns (v, chi2, jacobian)."""
        names, sc, lo, hi = self.layout(cand)
        v0 = np.clip(np.asarray(v0, float), lo + 1e-9 * sc, hi - 1e-9 * sc)
        fun = self.residual_fn(cand, base0, halves)
        # Solve in scaled variables t = v / scale: the finite-difference steps are then a
        # fixed fraction of each parameter's typical size, also where its value is zero.
        sol = scipy.optimize.least_squares(lambda t: fun(t * sc), v0 / sc, bounds=(lo / sc, hi / sc), method="trf",
                                           diff_step=1e-4, xtol=1e-7, ftol=1e-7, gtol=1e-8, max_nfev=max_nfev)
        v = sol.x * sc
        b, e = self.unpack(cand, v, base0)
        return v, self.chi2(self.model(b, e), halves), sol.jac / sc[None, :]

    def fit_candidate(self, cand: Candidate, v0: np.ndarray, base0: dict[str, float],
                      heldout: bool = True, full: bool = True) -> Fit:
        """Two-fold held-out fits (fit on one half, chi^2 on the other) and/or a fit on all data."""
        fit = Fit(cand, np.asarray(v0, float), *self.unpack(cand, np.asarray(v0, float), base0))
        if heldout:
            total = 0.0
            for train, test in ((0, 1), (1, 0)):
                v, _, _ = self.fit(cand, v0, base0, (train,))
                b, e = self.unpack(cand, v, base0)
                total += self.chi2(self.model(b, e), (test,))
                fit.fold_x.append(v)
            fit.heldout_chi2 = total
        if full:
            start = np.mean(fit.fold_x, axis=0) if fit.fold_x else v0
            v, chi2, J = self.fit(cand, start, base0, (0, 1))
            fit.x, fit.chi2 = v, chi2
            fit.base, fit.effects = self.unpack(cand, v, base0)
            fit.std = self._std(cand, v, J, chi2, base0)
        return fit

    def _std(self, cand: Candidate, v: np.ndarray, J: np.ndarray, chi2: float, base0: dict[str, float]) -> dict[str, float]:
        names, sc, _, _ = self.layout(cand)
        Js = J * sc[None, :]
        dof = max(J.shape[0] - J.shape[1], 1)
        s2 = max(chi2 / dof, 1.0)
        try:
            cov = np.linalg.pinv(Js.T @ Js) * np.outer(sc, sc) * s2 * HANN_ENBW_LINES  # Hann line correlation
        except np.linalg.LinAlgError:
            cov = np.full((len(names), len(names)), np.nan)
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        out: dict[str, float] = {}
        i = 0
        for k in cand.base:
            out[k] = float(base0[k] * math.exp(v[i]) * sd[i]); i += 1
        for n, ch in cand.effects:
            for ps in FIT_MODELS[n].params:
                out[param_prefix(n, ch) + ps.key] = float(sd[i]); i += 1
        return out

    def start_vector(self, cand: Candidate, prior: Fit | None, inits: dict[tuple[str, int | None], dict[str, float]]) -> np.ndarray:
        """Start from a previous fit's values where the variables coincide, else from inits / nulls."""
        names, sc, lo, hi = self.layout(cand)
        v = []
        prior_vals: dict[str, float] = {}
        if prior is not None:
            pn, _, _, _ = self.layout(prior.candidate)
            prior_vals = dict(zip(pn, prior.x))
        for k in cand.base:
            v.append(prior_vals.get(k, 0.0))
        for n, ch in cand.effects:
            init = inits.get((n, ch), {})
            for ps in FIT_MODELS[n].params:
                key = param_prefix(n, ch) + ps.key
                val = prior_vals.get(key, init.get(ps.key, ps.null))
                if val <= ps.lower:
                    val = ps.lower + 0.5 * ps.scale  # strictly inside the bounds for the solver
                v.append(val)
        return np.clip(np.array(v, float), lo, hi)

    # ---- screening -----------------------------------------------------------------------
    def score_test(self, current: Fit, name: str, channel: int | None) -> tuple[float, dict[str, float]]:
        """First-order chi^2 reduction from adding one effect to the current model.

        Jacobian columns of the whitened residual for the effect's parameters at their null
        (one-sided where the null is a bound), projected off the current model's own columns.
        The plate mode's frequency and damping enter nonlinearly, so its amplitude is scored on
        a frequency grid and the best frequency returned as the fit's start.
        """
        base0 = self.nominal
        pooled = self._pooled(current) and not FIT_MODELS[name].nonlinear
        r0 = self.residual_fn(current.candidate, base0, (0, 1), pooled)(current.x)
        Jc = self._jac(current.candidate, current.x, base0, pooled)
        grid = CATALOGUE[name].score_grid(self.data.sample_rate_hz, self.data.levels.force_rms_N)
        if grid is not None:
            # The effect's own finite trials (avis.plant.effects: a resonance's frequency grid,
            # a clip level, a skew), scored as chords from the current model (evaluated once).
            H0 = self.model(current.base, current.effects)
            best, best_init = 0.0, {}
            for trial, init in grid:
                H1 = self.model(current.base, list(current.effects) + [EffectInstance(name, channel, trial)])
                red = _projected_reduction(r0, Jc, self._column(H1 - H0, pooled)[:, None])
                if red > best:
                    best, best_init = red, init
            return best, best_init
        keys = [ps.key for ps in FIT_MODELS[name].params]
        cols = self._effect_columns(current, name, channel, {}, keys, pooled)
        red, step = _projected_reduction(r0, Jc, cols, with_step=True)
        # Gauss-Newton: minimise |r + J d|^2, d = -(J^T J)^-1 J^T r, columns per ps.scale.
        init = {}
        for ps, k in zip(FIT_MODELS[name].params, step):
            init[ps.key] = float(np.clip(ps.null - k * ps.scale, ps.lower, ps.upper))
        return red, init

    def score_parameters(self, current: Fit, bigger: Candidate) -> float:
        """Score test for freeing more layer-1 parameters (``bigger.base`` beyond the current)."""
        extra = [k for k in bigger.base if k not in current.candidate.base]
        pooled = self._pooled(current)
        r0 = self.residual_fn(current.candidate, self.nominal, (0, 1), pooled)(current.x)
        Jc = self._jac(current.candidate, current.x, self.nominal, pooled)
        H0 = self.model(current.base, current.effects)
        cols = []
        for k in extra:
            b = dict(current.base)
            b[k] *= 1.0 + BASE_SCALE
            cols.append(self._column(self.model(b, current.effects) - H0, pooled))
        return _projected_reduction(r0, Jc, np.column_stack(cols))

    def _jac(self, cand: Candidate, v: np.ndarray, base0: dict[str, float], pooled: bool) -> np.ndarray:
        key = (cand, tuple(np.round(v, 12)), pooled)
        cache = getattr(self, "_jac_cache", {})
        if key not in cache:
            fun = self.residual_fn(cand, base0, (0, 1), pooled)
            _, sc, _, _ = self.layout(cand)
            r0 = fun(v)
            cols = []
            for i in range(v.size):
                dv = v.copy(); dv[i] += 1e-3 * sc[i]
                cols.append((fun(dv) - r0) / (1e-3 * sc[i]) * sc[i])
            cache = {key: np.column_stack(cols) if cols else np.zeros((r0.size, 0))}
            self._jac_cache = cache
        return cache[key]

    def _effect_columns(self, current: Fit, name: str, channel: int | None, init: dict[str, float],
                        keys: list[str], pooled: bool) -> np.ndarray:
        spec = FIT_MODELS[name]
        vals = {ps.key: init.get(ps.key, ps.null) for ps in spec.params}
        base = current.base
        effs0 = list(current.effects)
        H0 = self.model(base, effs0 + [EffectInstance(name, channel, vals)])
        cols = []
        for ps in spec.params:
            if ps.key not in keys:
                continue
            step = ps.scale
            v2 = dict(vals); v2[ps.key] = vals[ps.key] + step
            H1 = self.model(base, effs0 + [EffectInstance(name, channel, v2)])
            cols.append(self._column(H1 - H0, pooled))
        return np.column_stack(cols)

    def _column(self, dH: np.ndarray, pooled: bool) -> np.ndarray:
        """Jacobian column (real stacking) of the compressed residual for a model change dH."""
        if not pooled and dH.shape[0] == 1:
            dH = np.broadcast_to(dH, (self.data.n_levels,) + dH.shape[1:])
        R, _, _ = self.compressed((0, 1), pooled)
        d = -np.einsum("gfab,gfb->gfa", R, dH.reshape(dH.shape[0], dH.shape[1], 16))
        return math.sqrt(2.0) * np.concatenate([d.real.ravel(), d.imag.ravel()])

    def _pooled(self, fit: "Fit") -> bool:
        return not any(FIT_MODELS[n].nonlinear for n, _ in fit.candidate.effects)
