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

from avis.recording import Recording, RecordingError, read_recording
from avis.tools.identification.excitation import (Bla, best_linear_approximation, detect_period,
                                                  local_polynomial_noise)
from avis.tools.identification.rig_fit import (EFFECT_FIELDS, EquationErrorFit, RigModel, SimulationError,
                                               choose_oversample, fit_equation_error, held_out_error,
                                               record_lines)
from avis.tools.identification.rigs import SingleMountRig, rig_from_config
from avis.tools.diagnosis.rig_frf import calibration, diagnose_rig_frf

FORMAT = "avis-diagnosis/1"
#: An effect is accepted when it lowers the held-out rms error by at least this factor ...
MIN_IMPROVEMENT = 0.8
#: ... and its coefficient exceeds this many standard deviations (spread over blocks).
MIN_SIGNIFICANCE = 4.0
#: Candidates within this fraction of the best held-out rms are reported as indistinguishable.
ALIKE = 0.05
#: Final residual above this multiple of the noise floor: the model does not explain the data.
UNEXPLAINED_RATIO = 3.0
#: A candidate is simulated only when its fit residual is below this fraction of the current one.
SCREEN = 0.95
#: Blocks of the estimation part refitted for the parameters' spread.
BLOCKS = 4
#: Effect -> (JSON parameter key, model field).
EFFECT_KEYS = {"cubic_stiffness": "k3_N_per_m3", "quadratic_stiffness": "k2_N_per_m2", "coulomb_friction": "force_N"}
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
    for col in (rig.input_column, rig.output_column):
        if not rec.has(col):
            raise error(f"{rec.path}: the rig file {rig.path} reads column {col!r}, the recording has "
                        f"{', '.join(rec.columns)} (set signals.input / signals.output)")
    u, y = (rec[c] * calibration(rec, c, error) for c in (rig.input_column, rig.output_column))
    if rec.n_samples < 2000:
        raise error(f"{rec.path}: {rec.n_samples} samples are too few for a rig diagnosis (at least 2000: a third is "
                    "held out, and the rest is split into blocks)")
    if np.std(u) == 0:
        raise error(f"{rec.path}: column {rig.input_column!r} carries no excitation")
    return u - u.mean(), y - y.mean()


def _noise_floor(u: np.ndarray, y: np.ndarray, held_out: slice, bla: Bla | None) -> tuple[float, str]:
    """Output noise rms over the held-out output's rms, and how the noise was estimated."""
    ref = float(np.std(y[held_out]))
    if bla is not None:
        part = bla.part
        P = part.period_samples
        use = bla.n_periods
        yy = y[part.stop - use * P: part.stop].reshape(use, P)
        noise = float(np.sqrt(np.mean(yy.var(axis=0, ddof=1))))
        return noise / ref, f"spread of the output over {use} periods of {P} samples"
    var = local_polynomial_noise(u, y)
    # Parseval for the one-sided DFT: mean square = (2 sum |Y_k|^2 - |Y_0|^2) / n^2.
    noise = float(np.sqrt(2 * np.sum(var[1:]) / y.size**2))
    return noise / ref, ("local polynomial method (smooth local FRF and transient per line): an upper bound, it "
                         "counts stochastic nonlinear distortion as noise")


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


def diagnose_rig(recording: str | Path | Recording, rig, *, error=ValueError) -> RigDiagnosis:
    """Diagnose a single-mount rig recording against its rig configuration.

    Parameters
    ----------
    recording : path or Recording
    rig : avis.config.RigConfig
        A single-mount rig with force input (displacement or acceleration output) is diagnosed in the time
        domain (module docstring); any other rig on its FRF (:mod:`rig_frf`).
    error : type
        Exception raised for unusable input (the caller's InputError subclass).
    """
    t0 = time.perf_counter()
    try:
        rec = recording if isinstance(recording, Recording) else read_recording(recording)
    except RecordingError as exc:
        raise error(str(exc)) from None
    fs = rec.sample_rate_hz
    if rig.kind != "single_mount" or rig.input != "force":
        # Actuator rigs, base excitation, acceleration output: linear models of the FRF.
        for col in (rig.input_column, rig.output_column):
            if not rec.has(col):
                raise error(f"{rec.path}: the rig file {rig.path} reads column {col!r}, the recording has "
                            f"{', '.join(rec.columns)} (set signals.input / signals.output)")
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
    nominal = RigModel(p.mass_kg, p.spring_stiffness_N_per_m + p.actuator_stiffness_N_per_m,
                       p.actuator_damping_Ns_per_m, p.input_gain_N_per_unit)
    free = sorted({FIT_FIELDS[f] for f in rig.fit}, key=lambda nm: list(PARAM_KEYS).index(nm))

    parts = detect_period(u)
    blas = [best_linear_approximation(u, y, fs, pt) for pt in parts if pt.n_periods >= 3]
    bla = max(blas, key=lambda b: b.n_periods) if blas else None
    floor, floor_how = _noise_floor(u, y, slice(ne, n), bla)

    ue, ye = u[:ne] - u[:ne].mean(), y[:ne] - y[:ne].mean()
    lines = record_lines(ue, ye, fs, output=output)

    def fit(effects: list[str]) -> EquationErrorFit:
        return fit_equation_error(ue, ye, fs, nominal, free=free, effects=effects, lines=lines)

    steps = choose_oversample(u, fs, max(nominal.natural_frequency_hz, 1e-6))

    def score(model: RigModel) -> SimulationError:
        return held_out_error(model, u, y, fs, ne, n, warmup=warm, output=output, oversample=steps)

    linear = fit([])
    # Warm-up before the scored samples: ten decay times 1 / (zeta w_n) of the slower of the
    # nominal and the updated model, at least a second, at most the fitted part.
    decay = max(1.0 / max(2 * np.pi * m.natural_frequency_hz * max(m.damping_ratio, 1e-3), 1e-9)
                for m in (nominal, linear.model))
    warm = int(min(ne, max(10 * decay * fs, fs)))
    if output == "accel":
        # The displacement regressors take the quasi-static part below f_n / 2 from the updated
        # linear model (the best linear approximation at this level; the small-signal part of a
        # nonlinear fit predicts it worse, tried).
        lines = record_lines(ue, ye, fs, output=output, model=linear.model)
    err = {"nominal": score(nominal), "updated_linear": score(linear.model)}
    accepted: list[str] = []
    current, cur_err = linear, err["updated_linear"]
    findings: list[dict] = []
    tried: list[dict] = []
    while len(accepted) < len(EFFECT_FIELDS):
        trials = []
        for e in EFFECT_FIELDS:
            if e in accepted:
                continue
            f = fit(accepted + [e])
            # Screen by the fit's own (output-error-like) residual: an effect that does not lower it
            # by 5 % cannot lower the held-out rms by 20 % (36 % in mean square); skip its simulation.
            if f.rss > SCREEN * current.rss:
                tried.append({"effect": e, "with": list(accepted), "held_out_nrmse": None,
                              "refused": f"fit residual {f.rss / current.rss:.3f} x the model without it"})
                continue
            trials.append((score(f.model), e, f))
        if not trials:
            break
        trials.sort(key=lambda t: t[0].rms)
        tried.extend({"effect": e, "with": list(accepted), "held_out_nrmse": s.nrmse} for s, e, _ in trials)
        best_err, best_e, best_f = trials[0]
        if best_err.rms > MIN_IMPROVEMENT * cur_err.rms:
            break
        spread = _block_spread(ue, ye, fs, nominal, free, accepted + [best_e], output)
        fld = EFFECT_FIELDS[best_e]
        value = getattr(best_f.model, fld)
        std = max(spread.get(fld, 0.0), best_f.std.get(fld, 0.0))
        if abs(value) < MIN_SIGNIFICANCE * std:
            tried[-len(trials)]["refused"] = f"coefficient {value:.4g} within {MIN_SIGNIFICANCE} x its std {std:.2g}"
            break
        alike = [{"effect": e, "residual_after": s.nrmse} for s, e, _ in trials[1:]
                 if s.rms <= (1 + ALIKE) * best_err.rms]
        findings.append({"effect": best_e, "channel": 1,
                         "parameters": {EFFECT_KEYS[best_e]: {"value": value, "std": std}},
                         "residual_before": cur_err.nrmse, "residual_after": best_err.nrmse,
                         "evidence": (f"simulating the held-out last third from the recorded input, the rms error "
                                      f"falls from {cur_err.rms:.4g} to {best_err.rms:.4g} (NRMSE "
                                      f"{100 * cur_err.nrmse:.2f} % -> {100 * best_err.nrmse:.2f} %) with {best_e}"),
                         "indistinguishable_from": alike, "_spread": spread})
        accepted.append(best_e)
        current, cur_err = best_f, best_err
    err["final"] = cur_err
    linear_std = _block_spread(ue, ye, fs, nominal, free, [], output)
    final_std = findings[-1].pop("_spread") if findings else linear_std
    for fnd in findings:
        fnd.pop("_spread", None)
    doc = _document(rec, rig, nominal, linear, current, err, floor, floor_how, bla, parts, findings, tried,
                    linear_std, final_std, ne, u, y, fs)
    out = RigDiagnosis(doc, rec.t[ne:], y[ne:], err, {"nominal": nominal, "updated_linear": linear.model,
                                                       "final": current.model}, bla, fs)
    out.elapsed_s = time.perf_counter() - t0
    doc["elapsed_s"] = out.elapsed_s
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
    residual = {"nominal": err["nominal"].nrmse, "parameters_updated": err["updated_linear"].nrmse,
                "final": err["final"].nrmse, "noise_floor": floor, "metric": METRIC, "noise_floor_method": floor_how}
    where = rig.output_column
    lin_err = err["updated_linear"].error
    mismatch = _bands(lin_err, fs, where)
    levels = _levels(lin_err, y[ne:] - y[ne:].mean(), fs)
    for m in mismatch:
        m["level"] = "all"
    if levels["high"] > 1.5 * levels["low"]:
        mismatch.append({"where": where, "band_hz": None, "level": "high", "share": None,
                         "relative_error_by_level": levels})
    unexplained = []
    if err["final"].nrmse > UNEXPLAINED_RATIO * floor:
        for b in _bands(err["final"].error, fs, where)[:3]:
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
        "channel": {"input": rig.input_column, "output": rig.output_column,
                    "units": rec.meta.get("units") or {}, "calibration": rec.meta.get("calibration") or {}},
        "residual": residual, "parameters": params, "mismatch": mismatch, "findings": findings,
        "unexplained": unexplained, "excitation": excitation,
        "time_domain": {"held_out_s": [ne / fs, u.size / fs],
                        **{k: {"rms": e.rms, "nrmse": e.nrmse} for k, e in err.items()}},
        "candidates_tried": tried,
        "final_model": {k: v for k, v in vars(final.model).items()},
    }
    doc["verdict"] = verdict(doc)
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
    parts.append(f"Held-out simulation NRMSE: nominal {100 * td['nominal']['nrmse']:.2f} %, updated linear "
                 f"{100 * td['updated_linear']['nrmse']:.2f} %, final {100 * td['final']['nrmse']:.2f} % "
                 f"(noise floor {100 * r['noise_floor']:.2f} %).")
    if doc["unexplained"]:
        u0 = doc["unexplained"][0]
        parts.append(f"The final model does not explain the data: its error is {u0['ratio_to_noise']:.1f} x the "
                     f"noise floor, mostly in {u0['band_hz'][0]:.4g}-{u0['band_hz'][1]:.4g} Hz.")
    return " ".join(parts)
