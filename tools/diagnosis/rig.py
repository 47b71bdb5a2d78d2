"""Diagnosis of a single-mount rig recording: the contract's three layers for one channel.

A rig recording has one input column and one output column (shared/docs/diagnosis-contract.md:
"A rig recording has the same shape, with `where` naming its single channel"). The layers:

1. **Parameters**: the nominal rig (the ``avis-rig/1`` file) and the linear rig updated to the
   estimation part of the record (the first two thirds), with standard deviations.
2. **Localisation**: the held-out simulation error of the updated linear model, by frequency
   band and by excitation level, against the noise floor; and for periodic excitation the
   best linear approximation's distortion at non-excited lines (:mod:`excitation`), direct
   evidence that the rig is not linear.
3. **Named physics**: the rig's nonlinear effects (:data:`rig_fit.EFFECT_FIELDS`) and the
   measurement layer's timing offset fitted one at a time (greedy forward selection, as the
   table's diagnosis does) and kept only when the tests of :mod:`rig_stats` agree: the fit's
   F-test with the effect's parameter counted, the held-out simulation's F-test on its
   effective samples, and the coefficient against its spread over blocks of the record.

Every residual is the held-out simulation NRMSE (rms of measured minus simulated output over
the rms of the output, the complete model with its offsets simulated from the recorded input),
so nominal, updated and final compare on one scale; the noise floor is on the same scale (from
the spread over periods when the input repeats, else from the local polynomial method on the
final model's held-out error, :mod:`rig_stats`). When the final residual stays above 3 x the
noise floor the ``unexplained`` list says where it sits. The final model goes into the document
as a simulable ``avis-rig-model/1`` (:mod:`rig_model`); ``validate`` scores the fit on a second
recording. A mount under base excitation with an accelerometer takes this path in its relative
motion (the inertial force -m d'' drives it).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from avis.recording import Recording
from avis.tools.identification.excitation import Bla, best_linear_approximation, detect_period
from avis.tools.identification.rig_fit import (EFFECT_FIELDS, TIMING_EFFECT, TIMING_FIELD, EquationErrorFit,
                                               RigModel, SimulationError, choose_oversample, fit_equation_error,
                                               held_out_error, record_lines)
from avis.tools.identification.rigs import SingleMountRig, rig_from_config
from avis.tools.diagnosis.rig_frf import calibration, diagnose_rig_frf, drive_column
from avis.tools.diagnosis.rig_document import FORMAT, PARAM_KEYS, UNEXPLAINED_RATIO, document, verdict  # noqa: F401
from avis.tools.diagnosis.rig_model import model_document, output_offset, read_rig_recording, reading
from avis.tools.diagnosis.rig_stats import (ALPHA, fit_refusal, held_out_test, input_correlation,
                                            residual_floor)

#: An effect's coefficient must exceed this many standard deviations (spread over blocks), besides
#: the fit's F-test and the held-out test of :mod:`rig_stats`.
MIN_SIGNIFICANCE = 4.0
#: Blocks of the estimation part refitted for the parameters' spread.
BLOCKS = 4
#: Effect -> (JSON parameter key, model field).
EFFECT_KEYS = {"cubic_stiffness": "k3_N_per_m3", "quadratic_stiffness": "k2_N_per_m2", "coulomb_friction": "force_N",
               "cubic_damping": "c3_Ns3_per_m3", "quintic_stiffness": "k5_N_per_m5", TIMING_EFFECT: "delay_s"}
#: The candidates: the nonlinear effects and the measurement layer's timing offset, name -> model field.
CANDIDATES = {**EFFECT_FIELDS, TIMING_EFFECT: TIMING_FIELD}
#: Config fit names -> model fields (k and ka both act on the total stiffness of one mount).
FIT_FIELDS = {"m": "mass_kg", "k": "stiffness_N_per_m", "ka": "stiffness_N_per_m", "Da": "damping_Ns_per_m",
              "gain": "input_gain_N_per_unit"}




@dataclass
class RigDiagnosis:
    """Outcome of :func:`diagnose_rig`: the JSON document and what the report plots need."""

    json: dict[str, Any]
    t: np.ndarray = field(repr=False)
    measured: np.ndarray = field(repr=False)
    errors: dict[str, SimulationError] = field(repr=False)
    models: dict[str, RigModel] = field(repr=False)
    bla: Bla | None = field(default=None, repr=False)
    sample_rate_hz: float = 0.0
    elapsed_s: float = 0.0


def _signals(rec: Recording, rig, error) -> tuple[np.ndarray, np.ndarray]:
    """The calibrated input and output of a rig recording, offsets kept (under base excitation the
    output less the input: the relative acceleration the mount's equation predicts)."""
    read_rig_recording(rec, rig, error)  # the columns
    u, y = (rec[c] * calibration(rec, c, error) for c in (drive_column(rig), rig.output_column))
    if rec.n_samples < 2000:
        raise error(f"{rec.path}: {rec.n_samples} samples are too few for a rig diagnosis (at least 2000: a third is "
                    "held out, and the rest is split into blocks)")
    if np.std(u) == 0:
        raise error(f"{rec.path}: column {drive_column(rig)!r} carries no excitation")
    if rig.input == "base_accel":  # the mount's relative acceleration z'' = x'' - d'' (same units)
        return u, y - u
    return u, y


def time_domain(rig) -> bool:
    """Whether a rig is diagnosed in the time domain: a single mount under force, or under base
    acceleration seen by an accelerometer with m fixed (the relative motion is then force-driven)."""
    if rig.kind != "single_mount":
        return False
    return rig.input == "force" or (rig.output == "accel" and "m" not in rig.fit)


def _period_floor(u: np.ndarray, y: np.ndarray, fs: float) -> tuple[float | None, str, Bla | None, list]:
    """Output noise rms from the spread over periods (None when the input does not repeat)."""
    uc, yc = u - u.mean(), y - y.mean()
    parts = detect_period(uc)
    blas = [best_linear_approximation(uc, yc, fs, pt) for pt in parts if pt.n_periods >= 3]
    bla = max(blas, key=lambda b: b.n_periods) if blas else None
    if bla is None:
        return None, "", None, parts
    P, use = bla.part.period_samples, bla.n_periods
    yy = yc[bla.part.stop - use * P: bla.part.stop].reshape(use, P)
    noise = float(np.sqrt(np.mean(yy.var(axis=0, ddof=1))))
    return noise, f"spread of the output over {use} periods of {P} samples", bla, parts


RESIDUAL_FLOOR = ("local polynomial method on the final model's held-out error (the input does not repeat): what is "
                  "not a smooth linear response to the input; noise plus any distortion the final model leaves, "
                  "never above the final residual, so a residual far above it means missing linear dynamics")


def _floor(noise: float | None, how: str, u: np.ndarray, e: SimulationError, ref: float) -> tuple[float, str]:
    if noise is not None:
        return noise / ref, how
    return residual_floor(u, e.error) / ref, RESIDUAL_FLOOR


def _block_spread(u: np.ndarray, y: np.ndarray, fs: float, start: RigModel, free: list[str],
                  effects: list[str], output: str = "disp") -> dict[str, float]:
    """Standard deviation of each fitted field from refits on BLOCKS blocks (spread / sqrt(BLOCKS))."""
    n = u.size // BLOCKS
    vals: dict[str, list[float]] = {}
    for b in range(BLOCKS):
        sl = slice(b * n, (b + 1) * n)
        fb = fit_equation_error(u[sl] - u[sl].mean(), y[sl] - y[sl].mean(), fs, start, free=free, effects=effects,
                                output=output)
        for nm in fb.fitted:
            vals.setdefault(nm, []).append(getattr(fb.model, nm))
    return {nm: float(np.std(v, ddof=1) / np.sqrt(len(v))) for nm, v in vals.items()}


def diagnose_rig(recording: str | Path | Recording, rig, *, error=ValueError,
                 validate: str | Path | Recording | None = None) -> RigDiagnosis:
    """Diagnose a single-mount rig recording against its rig configuration.

    Parameters
    ----------
    recording : path or Recording
    rig : avis.config.RigConfig
        A single-mount rig with force input (displacement or acceleration output) is diagnosed in the time
        domain (module docstring); any other rig on its FRF (:mod:`rig_frf`).
    error : type
        Exception raised for unusable input (the caller's InputError subclass).
    validate : path or Recording, optional
        A second recording of the same rig: the models fitted on ``recording`` are also scored on
        the whole of it (after a warm-up), as ``validation`` in the document.
    """
    if rig.kind == "stage":  # a guided mass recorded in closed loop (tools/diagnosis/stage.py)
        from avis.tools.diagnosis.stage import diagnose_stage

        if validate is not None:
            raise error(f"{rig.path}: --validate is not available for a stage yet; diagnose each recording")
        return diagnose_stage(recording, rig, error=error)
    t0 = time.perf_counter()
    rec = read_rig_recording(recording, rig, error)
    fs = rec.sample_rate_hz
    if not time_domain(rig):
        # Actuator rigs, base excitation with a displacement output or m fitted: linear models of the FRF.
        if validate is not None:
            raise error(f"{rig.path}: --validate needs a rig diagnosed in the time domain (a single mount under force, "
                        "or under base acceleration with an accelerometer); this one is diagnosed on its FRF")
        try:
            doc = diagnose_rig_frf(rec, rig, rig.output_column)
        except ValueError as exc:
            raise error(str(exc)) from None
        out = RigDiagnosis(doc, np.zeros(0), np.zeros(0), {}, {}, None, fs)
        out.elapsed_s = time.perf_counter() - t0
        doc["elapsed_s"] = out.elapsed_s
        return out
    u, y = _signals(rec, rig, error)
    output = rig.output
    n = u.size
    ne = (2 * n) // 3
    p = rig_from_config(rig)
    assert isinstance(p, SingleMountRig)  # the other rigs were diagnosed from their FRF above
    base = rig.input == "base_accel"
    # Under base excitation the mount's relative motion z = x - d obeys the force-driven equation with
    # the inertial force -m d'' (seed eq. 14 for one corner, no actuator force): gain -m, tied to m.
    nominal = RigModel(p.mass_kg, p.spring_stiffness_N_per_m + p.actuator_stiffness_N_per_m,
                       p.actuator_damping_Ns_per_m, -p.mass_kg if base else p.input_gain_N_per_unit)
    free = sorted({FIT_FIELDS[f] for f in rig.fit} - ({"input_gain_N_per_unit"} if base else set()),
                  key=lambda nm: list(PARAM_KEYS).index(nm))
    noise, noise_how, bla, parts = _period_floor(u, y, fs)

    u0 = float(np.mean(u[:ne]))
    ue, ye = u[:ne] - u0, y[:ne] - y[:ne].mean()
    lines = record_lines(ue, ye, fs, output=output)

    def fit(effects: list[str]) -> EquationErrorFit:
        return fit_equation_error(ue, ye, fs, nominal, free=free, effects=effects, lines=lines)

    steps = choose_oversample(u, fs, max(nominal.natural_frequency_hz, 1e-6))

    def offsets(model: RigModel) -> tuple[float, float]:
        return u0, output_offset(model, y[:ne], output)

    def score(model: RigModel) -> SimulationError:
        return held_out_error(model, u, y, fs, ne, n, warmup=warm, output=output, oversample=steps,
                              offsets=offsets(model))

    linear = fit([])
    # Warm-up before the scored samples: ten decay times 1 / (zeta w_n) of the slower of the
    # nominal and the updated model, at least a second, at most the fitted part.
    decay = max(_decay_s(m) for m in (nominal, linear.model))
    warm = int(min(ne, max(10 * decay * fs, fs)))
    if output == "accel":
        # The displacement regressors take the quasi-static part below f_n / 2 from the updated
        # linear model (the best linear approximation at this level; the small-signal part of a
        # nonlinear fit predicts it worse, tried).
        lines = record_lines(ue, ye, fs, output=output, model=linear.model)
    err = {"nominal": score(nominal), "updated_linear": score(linear.model)}
    current, cur_err, findings, tried = _select(fit, score, linear, err["updated_linear"], ue, ye, fs, nominal, free,
                                                output)
    err["final"] = cur_err
    linear_std = _block_spread(ue, ye, fs, nominal, free, [], output)
    final_std = findings[-1].pop("_spread") if findings else linear_std
    for fnd in findings:
        fnd.pop("_spread", None)
    ref = max(float(np.std(y[ne:])), 1e-300)
    floor, floor_how = _floor(noise, noise_how, u[ne:], cur_err, ref)
    u0_, y0 = offsets(current.model)
    held = {"recording": rec.path, "start_sample": ne, "stop_sample": n, "warmup_samples": warm, "oversample": steps,
            "rms": cur_err.rms, "nrmse": cur_err.nrmse, "mean": cur_err.mean}
    model_doc = model_document(current.model, u0=u0_, y0=y0, sample_rate_hz=fs, output=output, rig=rig, rec=rec,
                               held_out=held)
    doc = document(rec, rig, nominal, linear, current, err, floor, floor_how, bla, parts, findings, tried,
                    linear_std, final_std, ne, u, y, fs)
    doc["final_model"] = model_doc
    doc["residual"]["input_correlation"] = input_correlation(u[ne:], cur_err.error, int(2 * _decay_s(current.model) * fs))
    if validate is not None:
        models = {"nominal": nominal, "updated_linear": linear.model, "final": current.model}
        doc["validation"] = _validate(validate, rig, models, offsets, warm, error)
    doc["verdict"] = verdict(doc)
    out = RigDiagnosis(doc, rec.t[ne:], y[ne:], err, {"nominal": nominal, "updated_linear": linear.model,
                                                       "final": current.model}, bla, fs)
    out.elapsed_s = time.perf_counter() - t0
    doc["elapsed_s"] = out.elapsed_s
    return out


def _decay_s(m: RigModel) -> float:
    """The decay time 1 / (zeta w_n) of a model's linear part [s]."""
    return 1.0 / max(2 * np.pi * m.natural_frequency_hz * max(m.damping_ratio, 1e-3), 1e-9)


def _candidates(accepted: list[str]) -> list[str]:
    # The quintic spring is the next term of a polynomial spring: tried once the cubic one is in.
    return [e for e in CANDIDATES if e not in accepted and (e != "quintic_stiffness" or "cubic_stiffness" in accepted)]


def _select(fit, score, linear: EquationErrorFit, lin_err: SimulationError, ue, ye, fs, nominal, free,
            output) -> tuple[EquationErrorFit, SimulationError, list[dict], list[dict]]:
    """Greedy forward selection of the effects by the tests of :mod:`rig_stats`."""
    accepted: list[str] = []
    current, cur_err = linear, lin_err
    findings: list[dict] = []
    tried: list[dict] = []
    # The rms deflection and velocity the readings refer to, from the output's DFT (exact derivatives).
    s_ = 2j * np.pi * np.fft.rfftfreq(ye.size, 1 / fs)
    s_[0] = 1.0
    X = np.fft.rfft(ye) / (s_**2 if output == "accel" else 1.0)
    X[0] = 0.0
    x_rms, v_rms = (float(np.std(np.fft.irfft(Z, ye.size))) for Z in (X, s_ * X))
    while _candidates(accepted):
        trials = []
        for e in _candidates(accepted):
            f = fit(accepted + [e])
            # The fit must improve by more than noise would, the effect's parameter counted (F-test).
            pf, why = fit_refusal(e, current.rss, current.dof, f.rss, f.dof, f.model.coulomb_N)
            if why is not None:
                tried.append({"effect": e, "with": list(accepted), "held_out_nrmse": None, "fit_p_value": pf,
                              "refused": why})
                continue
            trials.append((score(f.model), e, f, pf))
        if not trials:
            break
        trials.sort(key=lambda t: t[0].rms)
        lag = max(10, int(2 * _decay_s(current.model) * fs))
        first = len(tried)
        for s_, e, _, pf in trials:
            F, ph = held_out_test(cur_err.error, s_.error, 1, lag)
            tried.append({"effect": e, "with": list(accepted), "held_out_nrmse": s_.nrmse, "fit_p_value": pf,
                          "held_out_F": F, "held_out_p_value": ph})
        best_err, best_e, best_f, _ = trials[0]
        ph = tried[first]["held_out_p_value"]
        if not ph < ALPHA:
            tried[first]["refused"] = f"held-out F-test p = {ph:.2g} > {ALPHA:g}"
            break
        spread = _block_spread(ue, ye, fs, nominal, free, accepted + [best_e], output)
        fld = CANDIDATES[best_e]
        value = getattr(best_f.model, fld)
        std = max(spread.get(fld, 0.0), best_f.std.get(fld, 0.0))
        if abs(value) < MIN_SIGNIFICANCE * std:
            tried[first]["refused"] = f"coefficient {value:.4g} within {MIN_SIGNIFICANCE} x its std {std:.2g}"
            break
        # Indistinguishable: candidates the held-out test cannot tell from the best one.
        alike = [{"effect": e, "residual_after": s_.nrmse} for s_, e, _, _ in trials[1:]
                 if held_out_test(s_.error, best_err.error, 1, lag)[1] > ALPHA]
        findings.append({"effect": best_e, "channel": 1,
                         "parameters": {EFFECT_KEYS[best_e]: {"value": value, "std": std}},
                         "residual_before": cur_err.nrmse, "residual_after": best_err.nrmse,
                         "reading": reading(best_e, value, best_f.model, x_rms, v_rms),
                         "evidence": (f"simulating the held-out last third from the recorded input, the rms error "
                                      f"falls from {cur_err.rms:.4g} to {best_err.rms:.4g} (NRMSE "
                                      f"{100 * cur_err.nrmse:.2f} % -> {100 * best_err.nrmse:.2f} %, held-out F-test p = {ph:.2g}) "
                                      f"with {best_e}; fit F-test p = {trials[0][3]:.2g}"),
                         "indistinguishable_from": alike, "_spread": spread})
        accepted.append(best_e)
        current, cur_err = best_f, best_err
    return current, cur_err, findings, tried


def _validate(source, rig, models: dict[str, RigModel], offsets, warm: int, error) -> dict[str, Any]:
    """Score the fitted models on a second recording, whole, after a warm-up from rest."""
    rec = read_rig_recording(source, rig, error)
    u, y = _signals(rec, rig, error)
    fs = rec.sample_rate_hz
    start = int(min(warm, u.size // 2))
    steps = choose_oversample(u, fs, max(models["final"].natural_frequency_hz, 1e-6))
    noise, how, _, _ = _period_floor(u, y, fs)
    out: dict[str, Any] = {"recording": rec.path, "scored_s": [start / fs, u.size / fs],
                           "unit": (rec.meta.get("units") or {}).get(rig.output_column, "")}
    for name, m in models.items():
        e = held_out_error(m, u, y, fs, start, u.size, warmup=start, output=rig.output, oversample=steps,
                           offsets=offsets(m))
        out[name] = {"rms": e.rms, "nrmse": e.nrmse, "mean": e.mean}
        if name == "final":
            out["noise_floor"], out["noise_floor_method"] = _floor(noise, how, u[start:], e,
                                                                   max(float(np.std(y[start:])), 1e-300))
    return out


