"""Diagnosis of a single-mount rig recording: the contract's three layers for one channel.

A rig recording has one input column and one output column (shared/docs/diagnosis-contract.md:
"A rig recording has the same shape, with `where` naming its single channel"). The layers:

1. **Parameters**: the nominal rig (the ``avis-rig/1`` file) and the linear rig updated to the
   estimation part of the record (the first two thirds), with standard deviations.
2. **Localisation**: the held-out simulation error of the updated linear model, by frequency
   band and by excitation level, against the noise floor; and for periodic excitation the
   best linear approximation's distortion at non-excited lines (:mod:`excitation`), direct
   evidence that the rig is not linear.
3. **Named physics**: the rig's nonlinear effects (:data:`rig_fit.EFFECT_FIELDS`) fitted one at
   a time (greedy forward selection, as the table's diagnosis does) and accepted only when the
   model with the effect simulates the held-out last third of the record clearly better, from
   the recorded input, than the model without it. An effect whose fitted coefficient is not
   significant against its spread over blocks of the record is refused.

Every residual is the held-out simulation NRMSE (rms of measured minus simulated output over
the rms of the output), so nominal, updated and final compare on one scale; the noise floor is
on the same scale (from the spread over periods when the input repeats, else from the
coherence, an upper bound since it counts distortion as noise). When the final residual stays
above 3 x the noise floor the ``unexplained`` list says where it sits.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal

from avis.recording import Recording
from avis.tools.identification.excitation import Bla, best_linear_approximation, detect_period
from avis.tools.identification.rig_fit import (EFFECT_FIELDS, TIMING_EFFECT, TIMING_FIELD, EquationErrorFit, RigModel, SimulationError,
                                               choose_oversample, fit_equation_error, held_out_error,
                                               record_lines)
from avis.tools.identification.rigs import SingleMountRig, rig_from_config
from avis.tools.diagnosis.rig_frf import calibration, diagnose_rig_frf, drive_column
from avis.tools.diagnosis.rig_model import (model_document, output_offset, read_rig_recording, reading,
                                            with_unit)
from avis.tools.diagnosis.rig_stats import (ALPHA, held_out_test, input_correlation, nested_f_test,
                                            residual_floor)

FORMAT = "avis-diagnosis/1"
#: An effect's coefficient must exceed this many standard deviations (spread over blocks), besides
#: the fit's F-test and the held-out test of :mod:`rig_stats`.
MIN_SIGNIFICANCE = 4.0
#: Final residual above this multiple of the noise floor: the model does not explain the data.
UNEXPLAINED_RATIO = 3.0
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
PARAM_KEYS = {"mass_kg": "mass_kg", "stiffness_N_per_m": "spring_stiffness_N_per_m",
              "damping_Ns_per_m": "actuator_damping_Ns_per_m", "input_gain_N_per_unit": "input_gain_N_per_unit"}
METRIC = ("held-out simulation NRMSE: rms of measured minus simulated output over the rms of the measured output, "
          "simulated from the recorded input over the last third of the record (not used for any fit)")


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


def _bands(err: np.ndarray, fs: float, where: str) -> list[dict]:
    """Where the error's power sits: the smallest set of octave bands holding 80 % of it."""
    nper = min(2048, err.size // 4)
    f, P = scipy.signal.welch(err, fs, nperseg=nper)
    edges = [0.0] + list(fs / 2 / 2.0 ** np.arange(7, -1, -1))
    total = float(np.sum(P)) or 1.0
    bands = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (f >= lo) & (f < hi) if hi < fs / 2 else (f >= lo)
        bands.append((float(np.sum(P[m])) / total, lo, hi))
    bands.sort(reverse=True)
    out, acc = [], 0.0
    for share, lo, hi in bands:
        if acc >= 0.8:
            break
        acc += share
        out.append({"where": where, "band_hz": [round(lo, 3), round(hi, 3)], "share": round(share, 3)})
    return out


def _levels(err: np.ndarray, meas: np.ndarray, fs: float) -> dict[str, float]:
    """Relative error by output level (thirds of the local rms over 0.1 s windows)."""
    w = max(8, int(0.1 * fs))
    nwin = err.size // w
    e = np.sqrt(np.mean(err[: nwin * w].reshape(nwin, w) ** 2, axis=1))
    a = np.sqrt(np.mean(meas[: nwin * w].reshape(nwin, w) ** 2, axis=1))
    order = np.argsort(a)
    thirds = np.array_split(order, 3)
    return {name: float(np.sqrt(np.mean(e[idx] ** 2)) / max(np.sqrt(np.mean(a[idx] ** 2)), 1e-300))
            for name, idx in zip(("low", "middle", "high"), thirds)}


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
    held = {"start_sample": ne, "stop_sample": n, "warmup_samples": warm, "oversample": steps,
            "rms": cur_err.rms, "nrmse": cur_err.nrmse, "mean": cur_err.mean}
    model_doc = model_document(current.model, u0=u0_, y0=y0, sample_rate_hz=fs, output=output, rig=rig, rec=rec,
                               held_out=held)
    doc = _document(rec, rig, nominal, linear, current, err, floor, floor_how, bla, parts, findings, tried,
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
            pf = nested_f_test(current.rss, current.dof, f.rss, f.dof)
            if pf > ALPHA:
                tried.append({"effect": e, "with": list(accepted), "held_out_nrmse": None, "fit_p_value": pf,
                              "refused": f"fit F-test p = {pf:.2g} > {ALPHA:g}"})
                continue
            if e == "coulomb_friction" and f.model.coulomb_N <= 0:
                # A negative dry-friction force feeds energy in: not friction, a damping that
                # falls with the velocity, which the fit may borrow it for (the Silverbox does).
                tried.append({"effect": e, "with": list(accepted), "held_out_nrmse": None, "fit_p_value": pf,
                              "refused": f"friction force {f.model.coulomb_N:.3g} <= 0 is not physical"})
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


def _document(rec, rig, nominal, linear, final, err, floor, floor_how, bla, parts, findings, tried, linear_std,
              final_std, ne, u, y, fs) -> dict[str, Any]:
    params = {}
    for nm in PARAM_KEYS:
        if nm in linear.fitted:
            std = max(linear.std.get(nm, 0.0), linear_std.get(nm, 0.0))
            params[PARAM_KEYS[nm]] = {"nominal": getattr(nominal, nm), "updated": getattr(linear.model, nm),
                                      "std": std, "final": getattr(final.model, nm),
                                      "final_std": max(final_std.get(nm, 0.0), final.std.get(nm, 0.0))}
    metric = METRIC + ("; under base excitation of the relative acceleration, output minus input" if
                       rig.input == "base_accel" else "")
    residual = {"nominal": err["nominal"].nrmse, "parameters_updated": err["updated_linear"].nrmse,
                "final": err["final"].nrmse, "noise_floor": floor, "metric": metric, "noise_floor_method": floor_how}
    where = rig.output_column
    lin_err = err["updated_linear"].error
    mismatch = _bands(lin_err - lin_err.mean(), fs, where)
    levels = _levels(lin_err - lin_err.mean(), y[ne:] - y[ne:].mean(), fs)
    for m in mismatch:
        m["level"] = "all"
    if levels["high"] > 1.5 * levels["low"]:
        mismatch.append({"where": where, "band_hz": None, "level": "high", "share": None,
                         "relative_error_by_level": levels})
    unexplained = []
    if err["final"].nrmse > UNEXPLAINED_RATIO * floor:
        for b in _bands(err["final"].error - err["final"].mean, fs, where)[:3]:
            unexplained.append({**b, "level": "all", "ratio_to_noise": err["final"].nrmse / floor,
                                "evidence": "final held-out simulation error above 3 x the noise floor; tried: " +
                                ", ".join(f"{t['effect']} (NRMSE {100 * t['held_out_nrmse']:.2f} %)" if t["held_out_nrmse"] is not None
                                          else f"{t['effect']} (no better fit)" for t in tried)
                                if tried else "no candidate was tried"})
    excitation: dict[str, Any] = {"periodic_parts": [
        {"start_s": pt.start / fs, "stop_s": pt.stop / fs, "period_samples": pt.period_samples,
         "n_periods": pt.n_periods} for pt in parts]}
    if bla is not None:
        excitation["bla"] = {"period_samples": bla.part.period_samples, "periods_used": bla.n_periods,
                             "excited_lines": int(bla.excited.sum()), "distortion": bla.distortion(),
                             "nonlinear": bla.nonlinear()}
    doc = {
        "format": FORMAT, "kind": "rig", "rig": rig.name, "recording": rec.path, "config": rig.path,
        "channel": {"input": drive_column(rig), "output": rig.output_column,
                    "units": rec.meta.get("units") or {}, "calibration": rec.meta.get("calibration") or {}},
        "residual": residual, "parameters": params, "mismatch": mismatch, "findings": findings,
        "unexplained": unexplained, "excitation": excitation,
        "time_domain": {"held_out_s": [ne / fs, u.size / fs], "unit": (rec.meta.get("units") or {}).get(where, ""),
                        **{k: {"rms": e.rms, "nrmse": e.nrmse, "mean": e.mean} for k, e in err.items()}},
        "candidates_tried": tried,
    }
    return doc


def verdict(doc: dict) -> str:
    """The report's first paragraph for a rig."""
    r, td = doc["residual"], doc["time_domain"]
    parts = []
    exc = doc["excitation"]
    if "bla" in exc:
        b = exc["bla"]
        worst = max(b["distortion"].items(), key=lambda kv: kv[1]["fraction_above_10x"], default=None)
        if b["nonlinear"] and worst:
            parts.append(f"The input repeats (period {b['period_samples']} samples, {b['periods_used']} periods used); "
                         f"the output at non-excited lines ({worst[0].replace('_', ' ')}) stands up to "
                         f"{worst[1]['max_power_ratio']:.3g} x the noise power: the rig is not linear.")
        else:
            parts.append(f"The input repeats (period {b['period_samples']} samples); the non-excited lines hold noise "
                         "only: no sign of nonlinear distortion.")
    upd = ", ".join(f"{k} {v['nominal']:.5g} -> {v['updated']:.5g} +- {v['std']:.2g}"
                    for k, v in doc["parameters"].items())
    parts.append(f"Updated linear parameters: {upd}.")
    if doc["findings"]:
        names = []
        for f in doc["findings"]:
            key, pv = next(iter(f["parameters"].items()))
            alike = ("; indistinguishable from " + ", ".join(a["effect"] for a in f["indistinguishable_from"])
                     if f["indistinguishable_from"] else "")
            names.append(f"{f['effect']} ({key} = {pv['value']:.4g} +- {pv['std']:.2g}){alike}")
        parts.append("The linear model is missing: " + "; ".join(names) + ".")
    else:
        parts.append("No nonlinear effect improves the held-out simulation significantly.")
    if td["updated_linear"]["rms"] > td["nominal"]["rms"]:
        parts.append("The updated linear model simulates the held-out part worse than the nominal one: the linear "
                     "fit to the first two thirds does not carry over, the response depends on the level.")
    unit = td.get("unit", "")
    floor_kind = ("from the periods" if r["noise_floor_method"].startswith("spread") else
                  "of the residual: the input does not repeat, so this is noise plus any distortion the model leaves")
    parts.append(f"Held-out simulation NRMSE: nominal {100 * td['nominal']['nrmse']:.2f} %, updated linear "
                 f"{100 * td['updated_linear']['nrmse']:.2f} %, final {100 * td['final']['nrmse']:.2f} % "
                 f"(rms {with_unit(td['final']['rms'], unit)}; noise floor {100 * r['noise_floor']:.2f} % "
                 f"{floor_kind}" + ("; the final model is at the noise" if r["final"] <= 1.05 * r["noise_floor"]
                                    else "") + ").")
    if "validation" in doc:
        v = doc["validation"]
        parts.append(f"On {Path(v['recording']).name} (not used for any fit): NRMSE nominal "
                     f"{100 * v['nominal']['nrmse']:.2f} %, updated linear {100 * v['updated_linear']['nrmse']:.2f} %, "
                     f"final {100 * v['final']['nrmse']:.2f} % (rms {with_unit(v['final']['rms'], v['unit'])}, of which "
                     f"a constant {with_unit(v['final']['mean'], v['unit'])}; noise floor "
                     f"{100 * v['noise_floor']:.2f} %).")
    if doc["unexplained"]:
        u0 = doc["unexplained"][0]
        parts.append(f"The final model does not explain the data: its error is {u0['ratio_to_noise']:.1f} x the "
                     f"noise floor, mostly in {u0['band_hz'][0]:.4g}-{u0['band_hz'][1]:.4g} Hz.")
    return " ".join(parts)
