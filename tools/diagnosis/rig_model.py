"""The rig diagnosis's final model as a document a user can simulate (``avis-rig-model/1``).

The fit works on signals with their offsets removed; a model a user simulates from the
recorded input needs them back. The document (``final_model`` of the diagnosis JSON, docs/rigs.md)
holds the equation

    m x'' + D x' + K x + k2 x^2 + k3 x^3 + k5 x^5 + c3 x'^3 + Fc tanh(x' / v_s) = g (u - u0)
    y = y0 + x            (output: disp)      or      y = y0 + x''      (output: accel)

with u and y the recording's input and output columns times their calibration factors (the
sidecar's ``calibration``), the sample rate, the units, and how the diagnosis scored it: the
input band-limited between samples, the state at rest ``warmup_samples`` before the first
scored sample, the error y - y_model over [start_sample, stop_sample) taken as it is (no mean
removed). u0 is the mean input of the estimation part; y0 its mean output minus the mean
deflection the model's even spring term gives there (the time average of the equation: K x_mean
= -k2 <x^2> - k3 <x^3> - k5 <x^5>, the moments from the centred output), so that y0 + x has the
estimation part's mean.
"""
from __future__ import annotations

import json
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from avis.tools.diagnosis.rig_frf import drive_column
from avis.tools.identification.rig_fit import RigModel, SimulationError, held_out_error

MODEL_FORMAT = "avis-rig-model/1"
EQUATION = ("m x'' + D x' + K x + k2 x^2 + k3 x^3 + k5 x^5 + c3 x'^3 + Fc tanh(x'/v_s) = g (u(t - tau) - u0); "
            "y = y0 + x (disp) or y = y0 + x'' (accel); u, y = recorded columns x calibration")
BASE_EQUATION = ("z = x - d: m z'' + D z' + K z + k2 z^2 + k3 z^3 + k5 z^5 + c3 z'^3 + Fc tanh(z'/v_s) = g (u(t - tau) - u0) "
                 "with g = -m and u the base acceleration d''; y = u + y0 + z'' (the output accelerometer); "
                 "u, y = recorded columns x calibration")
SYMBOLS = {"mass_kg": "m", "stiffness_N_per_m": "K", "damping_Ns_per_m": "D", "input_gain_N_per_unit": "g",
           "quadratic_N_per_m2": "k2", "cubic_N_per_m3": "k3", "quintic_N_per_m5": "k5",
           "cubic_damping_Ns3_per_m3": "c3", "coulomb_N": "Fc", "friction_velocity_m_per_s": "v_s",
           "input_delay_s": "tau"}


def output_offset(model: RigModel, y_est: np.ndarray, output: str) -> float:
    """y0 of the module docstring from the estimation part's output (recorded units)."""
    mean = float(np.mean(y_est))
    if output != "disp":
        return mean  # an accelerometer's mean is its offset: the model's mean acceleration is 0
    x = y_est - mean
    x2 = x * x
    shift = -(model.quadratic_N_per_m2 * np.mean(x2) + model.cubic_N_per_m3 * np.mean(x2 * x)
              + model.quintic_N_per_m5 * np.mean(x2 * x2 * x)) / model.stiffness_N_per_m
    return mean - float(shift)


def model_document(model: RigModel, *, u0: float, y0: float, sample_rate_hz: float, output: str, rig,
                   rec, held_out: dict[str, Any]) -> dict[str, Any]:
    """The ``avis-rig-model/1`` document (module docstring): parameters, offsets, scaling, protocol."""
    from avis.tools.diagnosis.rig_frf import calibration

    units = rec.meta.get("units") or {}
    base = rig.input == "base_accel"
    doc: dict[str, Any] = {"format": MODEL_FORMAT, "equation": BASE_EQUATION if base else EQUATION,
                           "output_kind": output, "input_kind": rig.input}
    doc.update({f.name: float(getattr(model, f.name)) for f in fields(model)})
    doc.update({
        "input_offset": float(u0), "output_offset": float(y0), "sample_rate_hz": float(sample_rate_hz),
        "input": {"column": drive_column(rig), "unit": units.get(drive_column(rig), ""),
                  "calibration": calibration(rec, drive_column(rig))},
        "output": {"column": rig.output_column, "unit": units.get(rig.output_column, ""),
                   "calibration": calibration(rec, rig.output_column)},
        "symbols": SYMBOLS,
        "simulation": ("the input band-limited between samples (polyphase FIR interpolation), from rest "
                       "warmup_samples before start_sample; the error y - y_model over [start_sample, stop_sample) "
                       "as it is"),
        "held_out": held_out,
    })
    return doc


def read_model(source: str | Path | dict, error=ValueError) -> tuple[RigModel, dict[str, Any]]:
    """The model and its document from a model file, a diagnosis JSON (its ``final_model``) or a dict."""
    if isinstance(source, dict):
        doc, where = source, "model"
    else:
        where = str(source)
        try:
            doc = json.loads(Path(source).read_text(encoding="utf-8"))
        except OSError as exc:
            raise error(f"{where}: cannot read the model: {exc.strerror or exc}") from None
        except json.JSONDecodeError as exc:
            raise error(f"{where}:{exc.lineno}: not JSON ({exc.msg})") from None
    if isinstance(doc, dict) and "final_model" in doc:
        doc, where = doc["final_model"], f"{where}: final_model"
    if not isinstance(doc, dict) or doc.get("format") != MODEL_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise error(f"{where}: not an {MODEL_FORMAT} model (format {got!r}); diagnose the rig again to get one")
    defaults = {f.name: f.default for f in fields(RigModel)} | dict.fromkeys(("input_offset", "output_offset",
                                                                             "sample_rate_hz"))
    values = {}
    for key, default in defaults.items():
        v = doc.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise error(f"{where}: key {key!r} must be a finite number, got {v!r}")
        values[key] = float(v)
    for key in ("input_offset", "output_offset", "sample_rate_hz"):
        values.pop(key)
    if (values["mass_kg"] <= 0 or doc.get("output_kind") not in ("disp", "accel")
            or doc.get("input_kind", "force") not in ("force", "base_accel")):
        raise error(f"{where}: mass_kg must be > 0, output_kind disp or accel, input_kind force or base_accel")
    return replace(RigModel(1.0, 1.0, 0.0), **values), doc


def score_model(model: RigModel, doc: dict[str, Any], u: np.ndarray, y: np.ndarray, start: int, stop: int,
                warmup: int, oversample: int) -> SimulationError:
    """The complete model's error on calibrated signals u, y over [start, stop) (module docstring)."""
    return held_out_error(model, u, y, doc["sample_rate_hz"], start, stop, warmup=warmup, output=doc["output_kind"],
                          oversample=oversample, offsets=(doc["input_offset"], doc["output_offset"]))


#: Units :func:`with_unit` gives an SI prefix.
PREFIXABLE = frozenset({"V", "m", "N", "A", "m/s", "m/s^2", "m/s2", "Pa", "W", "rad", "rad/s", "rad/s^2"})


def with_unit(value: float, unit: str) -> str:
    """``0.00043, 'V'`` -> ``'0.43 mV'``: the largest SI prefix that leaves at least 0.1 (a plain unit),
    the number alone without a unit."""
    if not unit:
        return f"{value:.3g}"
    if unit not in PREFIXABLE or value == 0:  # a unit with a prefix of its own (mV, mm/s^2) stays as it is
        return f"{value:.3g} {unit}"
    for factor, prefix in ((1.0, ""), (1e-3, "m"), (1e-6, "u"), (1e-9, "n")):
        if abs(value) >= 0.1 * factor or factor == 1e-9:
            return f"{value / factor:.3g} {prefix}{unit}"
    return f"{value:.3g} {unit}"  # pragma: no cover


def reading(effect: str, value: float, model: RigModel, x_rms: float, v_rms: float) -> str:
    """The physical reading of a fitted effect at the record's rms deflection and velocity."""
    K, D = model.stiffness_N_per_m, model.damping_Ns_per_m
    if effect == "cubic_stiffness":
        return (f"{'hardening' if value > 0 else 'softening'} spring: k3 / K = {value / K:.3g} per unit^2, the tangent "
                f"stiffness {100 * 3 * value * x_rms**2 / K:+.2g} % at the rms deflection {x_rms:.3g}")
    if effect == "quadratic_stiffness":
        return (f"asymmetric spring: the tangent stiffness differs by {100 * 4 * abs(value) * x_rms / K:.2g} % between "
                f"+ and - the rms deflection ({'stiffer' if value > 0 else 'softer'} on the + side)")
    if effect == "quintic_stiffness":
        return (f"higher-order spring term: k5 / K = {value / K:.3g} per unit^4, {100 * 5 * value * x_rms**4 / K:+.2g} % "
                "of the tangent stiffness at the rms deflection")
    if effect == "cubic_damping":
        return (f"velocity-dependent damping: the tangent damping {100 * 3 * value * v_rms**2 / max(D, 1e-300):+.2g} % "
                f"at the rms velocity {v_rms:.3g}")
    if effect == "timing_offset":
        return (f"timing offset: the output lags the input by {1e3 * value:.3g} ms more than the mount explains "
                "(acquisition skew between the channels, or a delay in the drive's amplifier or filter)")
    if effect == "coulomb_friction":
        return (f"dry friction: a force of {value:.3g} opposing the motion, {100 * value / max(K * x_rms, 1e-300):.2g} % "
                "of the rms spring force")
    return effect


def simulate_recording(model_source: str | Path | dict, recording, rig=None, *, error=ValueError) -> dict[str, Any]:
    """Simulate a model document from a recording's input; score it where the recording has the output.

    Parameters
    ----------
    model_source : path or dict
        An ``avis-rig-model/1`` document or a diagnosis JSON holding one as ``final_model``.
    recording : path or Recording
        Its input column (the model's, or the rig file's ``signals.input``) is the input.
    rig : avis.config.RigConfig, optional
        When given, its columns are used and must match the model's.
    error : type
        Exception raised for unusable input.

    Returns
    -------
    dict
        ``t``, ``u`` (recorded), ``y`` (simulated, in recorded units of the output column), the
        column names, and ``scores``: the error over the diagnosis's held-out window (when the
        recording is the diagnosed one) and over the whole record after the model's warm-up.
    """
    from avis.recording import Recording, RecordingError, read_recording
    from avis.tools.diagnosis.rig_frf import calibration
    from avis.tools.identification.rig_fit import choose_oversample, simulate

    model, doc = read_model(model_source, error)
    try:
        rec = recording if isinstance(recording, Recording) else read_recording(recording)
    except RecordingError as exc:
        raise error(str(exc)) from None
    cin, cout = doc["input"]["column"], doc["output"]["column"]
    if rig is not None and (drive_column(rig), rig.output_column) != (cin, cout):
        raise error(f"{rig.path}: reads {drive_column(rig)} -> {rig.output_column}, the model was fitted to {cin} -> {cout}")
    if not rec.has(cin):
        raise error(f"{rec.path}: the model's input column {cin!r} is missing (the recording has {', '.join(rec.columns)})")
    fs = rec.sample_rate_hz
    u_cal = calibration(rec, cin, error)
    u = rec[cin] * u_cal
    held = doc.get("held_out") or {}
    steps = int(held.get("oversample") or choose_oversample(u, fs, max(model.natural_frequency_hz, 1e-6)))
    base = doc.get("input_kind") == "base_accel"
    with np.errstate(all="ignore"):
        y = simulate(model, u - doc["input_offset"], fs, oversample=steps, output=doc["output_kind"]) + doc["output_offset"]
    # Under base excitation the scores are of the relative acceleration, as the diagnosis scored them.
    y_rel, y = y, y + (u if base else 0.0)
    out: dict[str, Any] = {"t": rec.t, "u": rec[cin], "input": cin, "output": cout, "scores": {},
                           "unit": (rec.meta.get("units") or {}).get(cout, doc["output"].get("unit", ""))}
    if rec.has(cout):
        y_cal = calibration(rec, cout, error)
        meas = rec[cout] * y_cal - (u if base else 0.0)
        warm = int(held.get("warmup_samples", 0))
        start, stop = int(held.get("start_sample", 0)), int(held.get("stop_sample", 0))
        # The held-out window belongs to the diagnosed recording, not to any other one.
        same = "recording" not in held or Path(str(held["recording"])).resolve() == Path(str(rec.path)).resolve()
        if same and 0 < start < stop <= u.size:
            e = score_model(model, doc, u, meas, start, stop, warm, steps)
            out["scores"]["held_out"] = {"start_sample": start, "stop_sample": stop, "warmup_samples": warm,
                                         "rms": e.rms, "nrmse": e.nrmse, "mean": e.mean}
        a = min(warm, u.size // 2)
        err = meas[a:] - y_rel[a:]
        out["scores"]["whole"] = {"start_sample": a, "stop_sample": int(u.size), "rms": float(np.sqrt(np.mean(err**2))),
                                  "nrmse": float(np.sqrt(np.mean(err**2)) / max(np.std(meas[a:]), 1e-300)),
                                  "mean": float(np.mean(err))}
        y = y / y_cal  # back to the recording's units
    out["y"] = y
    return out


def validate_identified(rig, params, frf_model, u_est: np.ndarray, y_est: np.ndarray, recording,
                        error=ValueError) -> dict[str, Any]:
    """Score a rig identified on one recording (``avis identify``) on a second one.

    A single mount under force input is simulated from the second recording's input (offsets
    from the first, as :func:`model_document` says) and scored in the time domain after a
    warm-up of ten decay times; other rigs by the relative FRF misfit against the second
    recording's FRF (:func:`rig_frf.rig_frf`).
    """
    from avis.tools.diagnosis.rig_frf import calibration, rig_frf
    from avis.tools.identification.rig_fit import choose_oversample

    rec = read_rig_recording(recording, rig, error)
    u = rec[drive_column(rig)] * calibration(rec, drive_column(rig), error)
    y = rec[rig.output_column] * calibration(rec, rig.output_column, error)
    unit = (rec.meta.get("units") or {}).get(rig.output_column, "")
    fs = rec.sample_rate_hz
    if rig.kind == "single_mount" and rig.input == "force":
        m = RigModel(params.mass_kg, params.spring_stiffness_N_per_m + params.actuator_stiffness_N_per_m,
                     params.actuator_damping_Ns_per_m, params.input_gain_N_per_unit)
        decay = 1.0 / max(2 * np.pi * m.natural_frequency_hz * max(m.damping_ratio, 1e-3), 1e-9)
        start = int(min(u.size // 2, max(10 * decay * fs, fs)))
        doc = {"sample_rate_hz": fs, "output_kind": rig.output, "input_offset": float(np.mean(u_est)),
               "output_offset": float(np.mean(y_est))}
        e = score_model(m, doc, u, y, start, u.size, start, choose_oversample(u, fs, max(m.natural_frequency_hz, 1e-6)))
        return {"recording": rec.path, "metric": "time-domain simulation error from the recorded input",
                "scored_s": [start / fs, u.size / fs], "unit": unit, "rms": e.rms, "nrmse": e.nrmse, "mean": e.mean}
    frf = rig_frf(u, y, fs)
    H = frf_model(params, frf["freqs_hz"])
    misfit = float(np.sqrt(np.sum(np.abs(H - frf["H"]) ** 2) / np.sum(np.abs(frf["H"]) ** 2)))
    return {"recording": rec.path, "metric": "relative FRF misfit on the second recording's excited lines",
            "misfit": misfit, "lines": int(frf["freqs_hz"].size)}


def read_rig_recording(recording, rig, error=ValueError):
    """A recording (path or :class:`avis.recording.Recording`) that has the rig file's two columns."""
    from avis.recording import Recording, RecordingError, read_recording

    try:
        rec = recording if isinstance(recording, Recording) else read_recording(recording)
    except RecordingError as exc:
        raise error(str(exc)) from None
    for col in (drive_column(rig), rig.output_column):
        if not rec.has(col):
            raise error(f"{rec.path}: the rig file {rig.path} reads column {col!r}, the recording has "
                        f"{', '.join(rec.columns)} (set signals.input / signals.output in the rig file)")
    return rec

