"""The offline steps of commissioning a table: judge the fit, check the new controllers against
the measured FRFs, compare the predicted transmissibility with the measured one.

``avis commission`` (avis.cli.commission) runs the daemon conversation; everything it decides
on is computed here, from recordings and designs, without the runtime:

* :func:`identify` -- the excitation's FRFs, the mass-line check and the model updating of
  k, ka, Da (seed section 5), with :func:`fit_checks`: the solver converged, the parameters
  are identifiable, each standard deviation is small, chi^2 per degree of freedom is near 1
  (the updated model explains the data down to the noise) and the fit did not get worse.
* :func:`measured_loop_checks` -- the designed controller K(z) closed around the *measured*
  plant FRF instead of the model: with M = K H (the loop broken at the plant input, the
  recorded u -> y already holding the runtime's timing), the smallest singular value of the
  return difference I - M over the well-measured lines (relative FRF std <= 10 %) and each
  loop-at-a-time phase margin
  (L_i = -(M_ii + M_io (I - M_oo)^-1 M_oi)), beside the same figures on the identified model.
* :func:`compare_transmissibility` -- the active transmissibility the design predicts on the
  identified model against the one measured from floor motion: peak [dB] of each and the
  largest difference where the measurement is coherent.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from avis.controllers.checks import MIN_PHASE_MARGIN_DEG, Check
from avis.plant import TableParameters, db
from avis.recording import Recording
from avis.tools.identification.context import (MassLineCheck, RecordingPayload, frf_for_recording,
                                               mass_line_check)
from avis.tools.identification.frf import FrfEstimate
from avis.tools.identification.updating import UpdateResult, table_frf, update_parameters

#: chi^2 per degree of freedom above this: the updated model leaves structure the noise does not.
MAX_CHI2 = 2.0
#: Largest accepted relative standard deviation of an updated parameter.
MAX_REL_STD = 0.02
#: Smallest accepted sigma_min(I + L) on the measured plant (0.5: >= 3.5 dB / 29 deg simultaneous).
MIN_RETURN_DIFFERENCE = 0.5
#: Largest accepted difference of sigma_min(I + L) between measured plant and identified model.
MAX_RETURN_DIFFERENCE_GAP = 0.15
#: Measured lines whose FRF matrix is known better than this (relative std) judge the loop.
MAX_REL_FRF_STD = 0.1
#: Phase margin every loop must keep on the measured plant [deg]: the design's own minimum
#: (MIN_PHASE_MARGIN_DEG of avis.controllers.checks, imported above), the same judgement on data.
#: Band and coherence of the transmissibility comparison.
COMPARE_BAND_HZ = (0.5, 40.0)
MIN_T_COHERENCE = 0.9


@dataclass(frozen=True)
class Identification:
    """Outcome of :func:`identify`."""

    frf: FrfEstimate = field(repr=False)
    result: UpdateResult = field(repr=False)
    mass: MassLineCheck
    checks: tuple[Check, ...]

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def summary(self) -> dict:
        r = self.result
        return {
            "passed": self.passed,
            "parameters": {n: {"start": r.values0[n], "updated": r.values[n], "std": r.std[n]} for n in r.names},
            "chi2": {"before": r.chi2_before, "after": r.chi2_after},
            "misfit": {"before": r.residual_before, "after": r.residual_after},
            "mass_line": {"ratio": self.mass.ratio, "band_hz": list(self.mass.band_hz), "message": self.mass.message},
            "frf": {"lines": int(self.frf.freqs_hz.size), "averages": self.frf.n_averages,
                    "line_spectrum": self.frf.line_spectrum},
            "checks": [c.summary() for c in self.checks],
        }


def fit_checks(result: UpdateResult, mass: MassLineCheck) -> tuple[Check, ...]:
    """The checks an updated payload must pass before it is written (module docstring)."""
    c = [Check("mass line matches the payload (ratio)", mass.ratio, "within 15 % of 1", mass.passed),
         Check("solver converged", float(result.fit.success), "1", bool(result.fit.success)),
         Check("parameters identifiable", float(result.fit.identifiable), "1", bool(result.fit.identifiable)),
         Check("chi^2 per degree of freedom after updating", result.chi2_after, f"<= {MAX_CHI2:g}",
               bool(result.chi2_after <= MAX_CHI2)),
         Check("chi^2 did not get worse", result.chi2_after / max(result.chi2_before, 1e-300), "<= 1",
               bool(result.chi2_after <= result.chi2_before * (1 + 1e-9)))]
    for n in result.names:
        rel = result.std[n] / abs(result.values[n]) if result.values[n] else np.inf
        c.append(Check(f"relative std of {n}", float(rel), f"<= {MAX_REL_STD:g}",
                       bool(np.isfinite(rel) and 0 < rel <= MAX_REL_STD)))
    return tuple(c)


def identify(rec: Recording, payload: RecordingPayload, names: Sequence[str] = ("k", "ka", "Da"),
             band_hz: tuple[float, float] = (1.0, 100.0)) -> Identification:
    """FRFs of the excitation recording, mass-line check, model updating and its checks.

    Raises
    ------
    avis.tools.identification.context.ContextError
        When the recording cannot give the FRFs.
    ValueError
        When the band holds too few lines to fit.
    """
    frf = frf_for_recording(rec)
    mass = mass_line_check(frf, payload)
    result = update_parameters(frf, payload.table, names=names, band_hz=band_hz)
    return Identification(frf, result, mass, fit_checks(result, mass))


def controller_frf(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, freqs_hz: np.ndarray,
                   rate_hz: float) -> np.ndarray:
    """K(z) = C (zI - A)^-1 B + D on z = e^{j w T}, shape (nf, 4, 4)."""
    z = np.exp(2j * np.pi * np.asarray(freqs_hz, float) / rate_hz)
    A, B, C, D = (np.atleast_2d(np.asarray(x, float)) for x in (A, B, C, D))
    if A.size == 0:
        return np.broadcast_to(D, (z.size,) + D.shape).astype(complex)
    X = np.linalg.solve(z[:, None, None] * np.eye(A.shape[0]) - A[None], np.broadcast_to(B.astype(complex),
                                                                                    (z.size,) + B.shape))
    return C[None] @ X + D[None]


def _loop_at_a_time(M: np.ndarray, i: int) -> np.ndarray:
    o = [j for j in range(4) if j != i]
    X = np.linalg.solve(np.eye(3) - M[:, o][:, :, o], M[:, o, i][:, :, None])[:, :, 0]
    return -(M[:, i, i] + np.einsum("fj,fj->f", M[:, i, o], X))


def _phase_margin_on_grid(L: np.ndarray, f: np.ndarray) -> tuple[float, float]:
    """Smallest phase margin over the gain crossings inside the grid [deg] and where [Hz]
    (inf, nan when |L| does not cross 1 inside it)."""
    lm = np.log(np.maximum(np.abs(L), 1e-300))
    pm, at = np.inf, np.nan
    for i in np.flatnonzero(np.sign(lm[:-1]) * np.sign(lm[1:]) < 0):
        w = lm[i] / (lm[i] - lm[i + 1])
        Lc = L[i] + w * (L[i + 1] - L[i])
        here = 180.0 - abs(np.degrees(np.angle(Lc)))
        if here < pm:
            pm, at = here, float(f[i] + w * (f[i + 1] - f[i]))
    return float(pm), at


@dataclass(frozen=True)
class LoopOnData:
    """The controller closed around the measured plant and around the identified model."""

    freqs_hz: np.ndarray = field(repr=False)
    return_difference_measured: np.ndarray = field(repr=False)
    return_difference_model: np.ndarray = field(repr=False)
    phase_margins_measured: tuple[tuple[float, float], ...]
    phase_margins_model: tuple[tuple[float, float], ...]
    checks: tuple[Check, ...]

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def summary(self) -> dict:
        return {"passed": self.passed, "band_hz": [float(self.freqs_hz[0]), float(self.freqs_hz[-1])],
                "min_return_difference": {"measured": float(self.return_difference_measured.min()),
                                          "model": float(self.return_difference_model.min())},
                "phase_margins_deg": {"measured": [m for m, _ in self.phase_margins_measured],
                                      "model": [m for m, _ in self.phase_margins_model]},
                "checks": [c.summary() for c in self.checks]}


def measured_loop_checks(design: Any, frf: FrfEstimate, identified: TableParameters) -> LoopOnData:
    """Close ``design`` (A, B, C, D, rate_hz) around the measured FRFs ``frf`` (module docstring).

    The model figures use the same sampled-data FRF the fit used, on the same lines, so the two
    differ only by what the measurement shows and the model does not.
    """
    # Only lines the measurement resolves judge the loop: below ~3 Hz the accelerance (~ w^2) is
    # buried in floor motion (relative error 20-80 %), and a noisy sigma there says nothing.
    rel = np.sqrt(np.sum(frf.H_std ** 2, axis=(1, 2)) / np.sum(np.abs(frf.H) ** 2, axis=(1, 2)))
    good = rel <= MAX_REL_FRF_STD
    if np.count_nonzero(good) < 3:
        raise ValueError(f"only {np.count_nonzero(good)} lines of the measured FRFs have a relative uncertainty below "
                         f"{100 * MAX_REL_FRF_STD:g} %: nothing to check the controller against")
    f = frf.freqs_hz[good]
    K = controller_frf(design.A, design.B, design.C, design.D, f, design.rate_hz)
    H_model = table_frf(identified, f, frf.output_kind, frf.sample_rate_hz)
    out = {}
    for label, H in (("measured", frf.H[good]), ("model", H_model)):
        M = K @ H  # positive-feedback loop at the plant input: v = K y, y = H v
        sv = np.linalg.svd(np.eye(4) - M, compute_uv=False)[:, -1]
        pms = tuple(_phase_margin_on_grid(_loop_at_a_time(M, i), f) for i in range(4))
        out[label] = (sv, pms)
    sv_m, pm_m = out["measured"]
    sv_i, pm_i = out["model"]
    checks = [Check("min sigma(I + L) on the measured plant", float(sv_m.min()), f">= {MIN_RETURN_DIFFERENCE:g}",
                    bool(sv_m.min() >= MIN_RETURN_DIFFERENCE)),
              Check("max |sigma(I + L) measured - model|", float(np.abs(sv_m - sv_i).max()),
                    f"<= {MAX_RETURN_DIFFERENCE_GAP:g}", bool(np.abs(sv_m - sv_i).max() <= MAX_RETURN_DIFFERENCE_GAP))]
    for i, (pm, at) in enumerate(pm_m):
        checks.append(Check(f"loop {i + 1} phase margin on the measured plant [deg]", pm,
                            f">= {MIN_PHASE_MARGIN_DEG:g}", bool(pm >= MIN_PHASE_MARGIN_DEG)))
    return LoopOnData(f, sv_m, sv_i, pm_m, pm_i, tuple(checks))


@dataclass(frozen=True)
class TransmissibilityComparison:
    """Predicted (design on the identified model) against measured active transmissibility."""

    predicted_peak_db: float
    predicted_peak_hz: float
    measured_peak_db: float
    measured_peak_hz: float
    max_difference_db: float
    rms_difference_db: float
    band_hz: tuple[float, float]
    lines: int

    @property
    def peak_difference_db(self) -> float:
        return self.measured_peak_db - self.predicted_peak_db

    def summary(self) -> dict:
        return {"predicted_peak_db": self.predicted_peak_db, "predicted_peak_hz": self.predicted_peak_hz,
                "measured_peak_db": self.measured_peak_db, "measured_peak_hz": self.measured_peak_hz,
                "peak_difference_db": self.peak_difference_db, "max_difference_db": self.max_difference_db,
                "rms_difference_db": self.rms_difference_db, "band_hz": list(self.band_hz), "lines": self.lines}


def compare_transmissibility(measured_f: np.ndarray, measured_T: np.ndarray, coherence: np.ndarray,
                             predicted_f: np.ndarray, predicted_T: np.ndarray,
                             band_hz: tuple[float, float] = COMPARE_BAND_HZ) -> TransmissibilityComparison:
    """Peaks and differences in dB over the coherent measured lines of ``band_hz``.

    Raises
    ------
    ValueError
        When no measured line in the band has coherence >= :data:`MIN_T_COHERENCE`.
    """
    f = np.asarray(measured_f, float)
    sel = (f >= band_hz[0]) & (f <= band_hz[1]) & (np.asarray(coherence) >= MIN_T_COHERENCE)
    if np.count_nonzero(sel) < 3:
        raise ValueError(f"no coherent transmissibility lines in {band_hz[0]:g}-{band_hz[1]:g} Hz (coherence >= "
                         f"{MIN_T_COHERENCE:g}): the floor moved too little or the record is too short")
    m_db = db(np.asarray(measured_T)[sel])
    p_mag = np.exp(np.interp(np.log(f[sel]), np.log(predicted_f), np.log(np.abs(predicted_T))))
    p_db = db(p_mag)
    pin = (predicted_f >= band_hz[0]) & (predicted_f <= band_hz[1])
    kp = int(np.argmax(np.abs(predicted_T[pin])))
    km = int(np.argmax(m_db))
    d = m_db - p_db
    return TransmissibilityComparison(float(db(np.abs(predicted_T[pin][kp]))), float(predicted_f[pin][kp]),
                                      float(m_db[km]), float(f[sel][km]), float(np.abs(d).max()),
                                      float(np.sqrt(np.mean(d**2))), band_hz, int(np.count_nonzero(sel)))
