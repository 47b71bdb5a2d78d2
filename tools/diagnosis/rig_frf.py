"""FRF-based diagnosis of the rigs the time-domain path does not cover.

The actuator rig (seed section 4.3, eq. 31: force over coil voltage) and the single-mount rig
under base excitation are linear models of a measured FRF. Their diagnosis has the contract's
three layers on the FRF (:mod:`avis.tools.diagnosis.rig` does the single-mount rig with force
input in the time domain):

1. parameters: the rig file's fit parameters updated to the FRF (:mod:`rigs`);
2. localisation: the weighted residual by octave band against the FRF's own noise;
3. named physics: for the actuator rig the coil inductance, which the seed neglects, is the
   ``actuator_lag`` effect (a first-order pole at R / (2 pi L)): accepted only when the F-test
   of :func:`rigs.fit_actuator` says the data show it. A residual above 3 x the noise floor
   is listed as ``unexplained``.

The residual is the relative FRF misfit sqrt(sum |H_model - H|^2 / sum |H|^2) over the excited
lines; its noise floor the same ratio for the FRF's standard deviations, the misfit an exact
model would leave.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import scipy.signal

from avis.tools.identification.excitation import best_linear_approximation, detect_period
from avis.tools.identification.rigs import (ACTUATOR_NAMES, ActuatorRig, SINGLE_MOUNT_NAMES, actuator_frf, fit_actuator,
                                            SingleMountRig, fit_single_mount, rig_from_config, single_mount_frf)

METRIC = ("relative FRF misfit sqrt(sum |H_model - H|^2 / sum |H|^2) over the excited lines; noise_floor is the same "
          "ratio for the FRF's standard deviations")


def calibration(rec, column: str, error=ValueError) -> float:
    """The sidecar's calibration factor for a column (``calibration: {x1: 1.0e-3}``: physical value =
    factor x recorded value), 1 when none is given. The importer's ``calibration_applied`` is not
    applied again."""
    cal = rec.meta.get("calibration") or {}
    if not isinstance(cal, dict):
        raise error(f"{rec.path}: sidecar key 'calibration' must map columns to factors, got {cal!r}")
    f = cal.get(column, 1.0)
    if isinstance(f, bool) or not isinstance(f, (int, float)) or not np.isfinite(f) or f == 0:
        raise error(f"{rec.path}: sidecar calibration for {column!r} must be a finite non-zero number, got {f!r}")
    return float(f)


def drive_column(rig) -> str:
    """The column that drives the rig: the base acceleration's (``signals.base``, default ``b1``) under
    base excitation, else ``signals.input``."""
    return (rig.base_column or rig.input_column) if rig.input == "base_accel" else rig.input_column


def rig_frf(u: np.ndarray, y: np.ndarray, fs: float) -> dict[str, Any]:
    """The rig's measured FRF on its excited lines, with a standard deviation per line.

    The best linear approximation of the longest repeating part when the input repeats (noise
    from the spread over periods), else Welch's H1 over the whole record with the standard
    deviation from the coherence, sigma_H = |H| sqrt((1 - g^2) / (2 n_avg g^2)).
    """
    u = u - u.mean()
    y = y - y.mean()
    parts = [p for p in detect_period(u) if p.n_periods >= 3]
    if parts:
        part = max(parts, key=lambda p: p.n_periods)
        bla = best_linear_approximation(u, y, fs, part)
        return {"freqs_hz": bla.freqs_hz, "H": bla.G, "std": bla.G_std, "method": "bla",
                "period_samples": part.period_samples, "n_periods": bla.n_periods,
                "nonlinear_distortion": bla.distortion(), "nonlinear": bla.nonlinear()}
    nper = int(2 ** np.floor(np.log2(max(256, u.size // 16))))
    f, Puu = scipy.signal.welch(u, fs, nperseg=nper)
    _, Puy = scipy.signal.csd(u, y, fs, nperseg=nper)
    _, Pyy = scipy.signal.welch(y, fs, nperseg=nper)
    H = Puy / np.maximum(Puu, 1e-300)
    coh = np.clip(np.abs(Puy) ** 2 / np.maximum(Puu * Pyy, 1e-300), 1e-6, 1 - 1e-9)
    n_avg = max(1.0, 2 * u.size / nper - 1)
    std = np.abs(H) * np.sqrt((1 - coh) / (2 * n_avg * coh))
    keep = (Puu > 1e-2 * Puu.max()) & (f > 0)
    return {"freqs_hz": f[keep], "H": H[keep], "std": std[keep], "method": "h1_welch", "nperseg": nper,
            "median_coherence": float(np.median(coh[keep]))}


def fit_rig_frf(rig, frf: dict[str, Any], coil: str = "auto"):
    """Fit the rig file's model to a measured FRF; returns (fit, model function, name map)."""
    if rig.kind == "stage":  # recorded in closed loop: an open-loop FRF of u -> x is the loop's, not the stage's
        raise ValueError("a stage is recorded in closed loop, where the FRF from the controller's output to the "
                         "position is biased by the loop; diagnose it with 'avis diagnose' (the instrumental fit "
                         "of tools/identification/stage_fit.py)")
    p0 = rig_from_config(rig)
    weights = 1.0 / np.maximum(frf["std"], 1e-12 * np.abs(frf["H"]).max())
    if isinstance(p0, SingleMountRig):  # rig.kind == "single_mount"
        fit = fit_single_mount(frf["freqs_hz"], frf["H"], p0, names=rig.fit, input=rig.input, output=rig.output,
                               weights=weights)
        return fit, (lambda p, f: single_mount_frf(p, f, rig.input, rig.output)), SINGLE_MOUNT_NAMES
    assert isinstance(p0, ActuatorRig)  # the stage was refused above
    fit = fit_actuator(frf["freqs_hz"], frf["H"], p0, names=rig.fit, coil=coil, weights=weights)
    return fit, actuator_frf, ACTUATOR_NAMES


def _misfit(Hm: np.ndarray, H: np.ndarray) -> float:
    return float(np.sqrt(np.sum(np.abs(Hm - H) ** 2) / np.sum(np.abs(H) ** 2)))


def diagnose_rig_frf(rec, rig, where: str) -> dict[str, Any]:
    """The avis-diagnosis/1 document of an actuator rig or a base-excited single mount."""
    frf = rig_frf(rec[drive_column(rig)] * calibration(rec, drive_column(rig)),
                  rec[rig.output_column] * calibration(rec, rig.output_column), rec.sample_rate_hz)
    if frf["freqs_hz"].size < 8:
        raise ValueError(f"{rec.path}: only {frf['freqs_hz'].size} excited lines; the rig fit needs a broadband input")
    f, H, std = frf["freqs_hz"], frf["H"], frf["std"]
    p0 = rig_from_config(rig)
    linear, model, names = fit_rig_frf(rig, frf, coil="without")
    final = linear
    findings: list[dict[str, Any]] = []
    if rig.kind == "actuator":
        with_coil, _, _ = fit_rig_frf(rig, frf, coil="auto")
        if with_coil.coil_pole_detected:
            final = with_coil
            pole = with_coil.params.coil_pole_hz
            L, sL = with_coil.values["L"], with_coil.std["L"]
            findings.append({
                "effect": "actuator_lag", "channel": 1,
                "parameters": {"corner_hz": {"value": pole, "std": pole * sL / L if L > 0 else float("nan")},
                               "inductance_H": {"value": L, "std": sL}},
                "residual_before": _misfit(model(linear.params, f), H),
                "residual_after": _misfit(model(with_coil.params, f), H),
                "evidence": f"the coil inductance (eq. 27, neglected by the seed) is significant: F-test p = "
                            f"{with_coil.p_value:.2g}", "indistinguishable_from": []})
    floor = float(np.sqrt(np.sum(std**2) / np.sum(np.abs(H) ** 2)))
    res: dict[str, Any] = {"nominal": _misfit(model(p0, f), H), "parameters_updated": _misfit(model(linear.params, f), H),
                           "final": _misfit(model(final.params, f), H), "noise_floor": floor, "metric": METRIC}
    params: dict[str, dict[str, float]] = {
        names[n]: {"nominal": float(getattr(p0, names[n])), "updated": linear.values[n], "std": linear.std[n]}
        for n in linear.names}
    err = np.abs(model(final.params, f) - H) ** 2
    edges = np.geomspace(max(f.min(), 1e-3), f.max() * 1.0001, 9)
    mismatch, unexplained = [], []
    total = float(err.sum()) or 1.0
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (f >= lo) & (f < hi)
        if not m.any():
            continue
        share = float(err[m].sum()) / total
        ratio = float(np.sqrt(err[m].sum() / max(np.sum(std[m] ** 2), 1e-300)))
        if share > 0.1:
            mismatch.append({"where": where, "band_hz": [float(lo), float(hi)], "share": share, "level": "all"})
        if res["final"] > 3 * floor and ratio > 3 and share > 0.1:
            unexplained.append({"where": where, "band_hz": [float(lo), float(hi)], "level": "all",
                                "ratio_to_noise": ratio, "evidence": "FRF residual of the final model above 3 x "
                                "its noise in this band; tried: " + ("actuator_lag" if rig.kind == "actuator"
                                                                      else "none (linear rig model)")})
    verdict = (f"FRF by {frf['method']} on {f.size} lines. Updated: " +
               ", ".join(f"{k} {v['nominal']:.5g} -> {v['updated']:.5g} +- {v['std']:.2g}" for k, v in params.items())
               + ". " + ("The model is missing: " + ", ".join(x["effect"] for x in findings) + ". " if findings else
                         "No missing physics found. ")
               + f"FRF misfit: nominal {100 * res['nominal']:.2f} %, updated {100 * res['parameters_updated']:.2f} %, "
               f"final {100 * res['final']:.2f} % (noise floor {100 * floor:.2f} %)."
               + (" The final model does not explain the data." if unexplained else ""))
    return {"format": "avis-diagnosis/1", "kind": "rig", "rig": rig.name, "recording": rec.path, "config": rig.path,
            "channel": {"input": drive_column(rig), "output": rig.output_column,
                        "units": rec.meta.get("units") or {}},
            "residual": res, "parameters": params, "mismatch": mismatch, "findings": findings,
            "unexplained": unexplained, "excitation": {k: v for k, v in frf.items() if k not in ("freqs_hz", "H", "std")},
            "verdict": verdict}
