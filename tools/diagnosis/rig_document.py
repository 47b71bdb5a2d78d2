"""The rig diagnosis's document: the avis-diagnosis/1 JSON of :mod:`rig` and its verdict.

The residuals, parameters, localisation (where the updated linear model's held-out error sits,
by octave band and by output level), ``unexplained`` (the final error's bands when it stays
above ``UNEXPLAINED_RATIO`` x the noise floor) and the verdict paragraph, built from what
:func:`rig.diagnose_rig` computed.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal

from avis.tools.diagnosis.rig_frf import drive_column
from avis.tools.diagnosis.rig_model import with_unit

FORMAT = "avis-diagnosis/1"
#: Final residual above this multiple of the noise floor: the model does not explain the data.
UNEXPLAINED_RATIO = 3.0
#: Model fields -> the rig file's keys, as the JSON's ``parameters`` name them.
PARAM_KEYS = {"mass_kg": "mass_kg", "stiffness_N_per_m": "spring_stiffness_N_per_m",
              "damping_Ns_per_m": "actuator_damping_Ns_per_m", "input_gain_N_per_unit": "input_gain_N_per_unit"}
METRIC = ("held-out simulation NRMSE: rms of measured minus simulated output over the rms of the measured output, "
          "simulated from the recorded input over the last third of the record (not used for any fit)")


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


def document(rec, rig, nominal, linear, final, err, floor, floor_how, bla, parts, findings, tried, linear_std,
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
