"""Diagnosis of a positioning stage recorded in closed loop (``kind: stage``, docs/rigs.md).

The layers of the rig diagnosis (:mod:`rig`) for a guided mass without a spring:

1. **Parameters**: the nominal stage (the rig file) and the linear stage m x'' + D x' = g u
   updated to the estimation part (the first two thirds), by instrumental variables when the
   reference and the loop are recorded (:mod:`avis.tools.identification.stage_fit`), else by
   the least-squares equation error, which closed loop biases (the document says so).
2. **Named physics**: the candidates of :data:`stage_fit.STAGE_EFFECTS`, greedily, each kept
   only when the tests of :mod:`rig_stats` agree (the fit's F-test with its parameter counted,
   the held-out F-test on the remaining error's effective samples, the coefficient above 4
   standard deviations of its spread over four blocks), as for a mount.
3. **Held-out scores** over the last third, not used for any fit: the force the model
   predicts from the recorded motion (the inverse model, m x'' + friction(x') over g, against
   the recorded controller output, in percent of its rms; the selection's held-out test is on
   this error), and, when the loop is known, the model simulated in its loop from the recorded
   reference (position error in metres and against the recorded servo error r - x).
"""
from __future__ import annotations

import time
from dataclasses import asdict
from typing import Any

import numpy as np

from avis.tools.diagnosis.rig_frf import calibration, drive_column
from avis.tools.diagnosis.rig_model import read_rig_recording
from avis.tools.diagnosis.rig_stats import ALPHA, fit_refusal, held_out_test
from avis.tools.identification.rigs import StageRig, rig_from_config
from avis.tools.identification.stage_fit import (FRICTION_VELOCITY_FRACTION, STAGE_AFTER, STAGE_EFFECTS, STAGE_LINEAR,
                                                 Loop, StageFit, StageModel, StageRegressors, fit_stage,
                                                 inverse_force, regressors, simulate_loop)

#: Coefficient against its spread over blocks, as for a mount (:data:`rig.MIN_SIGNIFICANCE`).
MIN_SIGNIFICANCE = 4.0
BLOCKS = 4
#: Effect -> JSON parameter key.
STAGE_KEYS = {"coulomb_friction": "force_N", "coulomb_asymmetry": "asymmetry_N",
              "viscous_asymmetry": "asymmetry_Ns_per_m", "force_offset": "offset_N"}
#: Substeps of the loop simulations (midpoint rule: 0.25 ms steps at 1 kHz, far below the loop's time constants).
SUBSTEPS = 4
#: The rig file's controller must reproduce the recorded output to this relative rms (round-off, an
#: output quantiser) for the loop simulation to be the loop that ran.
CONTROLLER_TOLERANCE = 0.01
CLOSED_LOOP_LS = ("least-squares equation error: no reference column, or no controller in the rig file, so no "
                  "instrument; in closed loop the controller's output reacts to the noise the loop has seen and the "
                  "acceleration carries the encoder's noise twice differentiated, which biases the mass low (about "
                  "5 % on the generated records of tests/tools/identification/test_stage_fit.py)")
INSTRUMENTAL = ("instrumental variables: the regressors of the loop simulated noise-free from the recorded reference "
                "with the current model, uncorrelated with the record's force noise and encoder quantisation")


def reading(effect: str, m: StageModel, rms_force: float) -> str:
    """The physical reading of a stage effect (the candidates of :data:`STAGE_EFFECTS`)."""
    if effect == "coulomb_friction":
        return (f"dry friction: {m.coulomb_N:.3g} N against the motion ({100 * m.coulomb_N / max(rms_force, 1e-300):.2g} % "
                "of the rms motor force), smoothed over v_s = "
                f"{1e3 * m.friction_velocity_m_per_s:.3g} mm/s")
    if effect == "coulomb_asymmetry":
        return (f"direction-dependent dry friction: {m.coulomb_N + m.coulomb_asymmetry_N:.3g} N against forward motion, "
                f"{m.coulomb_N - m.coulomb_asymmetry_N:.3g} N against backward (a seal, a preload or a cable that "
                "drags one way more than the other)")
    if effect == "viscous_asymmetry":
        return (f"direction-dependent viscous friction: {m.damping_Ns_per_m + m.damping_asymmetry_Ns_per_m:.3g} N s/m "
                f"forward, {m.damping_Ns_per_m - m.damping_asymmetry_Ns_per_m:.3g} N s/m backward")
    if effect == "force_offset":
        tilt = np.degrees(np.arcsin(np.clip(m.offset_N / (9.81 * m.mass_kg), -1, 1)))
        return (f"a constant force of {m.offset_N:.3g} N against the positive direction, at rest too: cable drag, or "
                f"gravity on a guide tilted by {tilt:.3g} deg, or an amplifier offset of "
                f"{m.offset_N / m.input_gain_N_per_unit:.3g} input units")
    return effect


def _signals(rec, rig, error) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    u = rec[drive_column(rig)] * calibration(rec, drive_column(rig), error)
    x = rec[rig.output_column] * calibration(rec, rig.output_column, error)
    ref = rig.reference_column
    r = rec[ref] * calibration(rec, ref, error) if ref is not None and rec.has(ref) else None
    if rec.n_samples < 2000:
        raise error(f"{rec.path}: {rec.n_samples} samples are too few for a stage diagnosis (at least 2000)")
    if np.std(x) == 0 or np.std(u) == 0:
        raise error(f"{rec.path}: the stage does not move (column {rig.output_column!r} or {drive_column(rig)!r} "
                    "is constant)")
    return u, x, r


def diagnose_stage(recording, rig, *, error=ValueError):
    """Diagnose a stage recording (module docstring); returns a :class:`rig.RigDiagnosis`.

    Parameters
    ----------
    recording : path or Recording
        Columns: the controller output (``signals.input``), the encoder position
        (``signals.output``) and, for the instrumental fit and the loop simulation, the reference
        (``signals.reference``, default r1 when the rig file has ``stage.controller``).
    rig : avis.config.RigConfig
        Of kind ``stage``.
    error : type
        Exception raised for unusable input.
    """
    from avis.tools.diagnosis.rig import RigDiagnosis

    t0 = time.perf_counter()
    rec = read_rig_recording(recording, rig, error)
    fs = rec.sample_rate_hz
    u, x, r = _signals(rec, rig, error)
    p = rig_from_config(rig)
    assert isinstance(p, StageRig)
    ctl = rig.section["controller"]
    loop = Loop(ctl["kp_unit_per_m"], ctl["kd_unit_s_per_m"]) if "kp_unit_per_m" in ctl else None
    n = u.size
    ne = (2 * n) // 3
    reg = regressors(u, x, fs)
    est, held = slice(0, ne - 2), slice(ne - 1, n - 2)  # regressor k sits at sample k + 1
    v_rms = float(np.std(reg.v[est]))
    nominal = StageModel(p.mass_kg, p.damping_Ns_per_m, p.input_gain_N_per_unit,
                         friction_velocity_m_per_s=FRICTION_VELOCITY_FRACTION * v_rms)
    free = [STAGE_LINEAR[f] for f in STAGE_LINEAR if f in rig.fit]
    notes = []
    controller_check = None
    if r is not None and loop is not None:
        method = INSTRUMENTAL
        # The rig file's loop applied to the recorded reference and position must give the recorded
        # output; if not, the loop simulated is not the one that ran. The instruments stay valid (they
        # depend on the reference alone, never on the record's noise), the position score does not.
        e = r - x
        law = loop.kp_unit_per_m * e
        law[1:] += loop.kd_unit_s_per_m * fs * np.diff(e)
        mismatch = float(np.sqrt(np.mean((u[1:] - law[1:]) ** 2)) / max(np.sqrt(np.mean(u[1:] ** 2)), 1e-300))
        controller_check = {"relative_rms": mismatch, "ok": mismatch < CONTROLLER_TOLERANCE}
        if not controller_check["ok"]:
            notes.append(f"the rig file's controller applied to the recorded reference and position differs from the "
                         f"recorded output by {100 * mismatch:.3g} % rms: the loop that ran is another one, so the "
                         "position scores are not the stage's (the instrumental fit is still consistent)")

        def instruments(model: StageModel) -> StageRegressors:
            run = simulate_loop(model, loop, r, fs, substeps=SUBSTEPS, x0=float(x[0]))
            return regressors(run.u, run.x, fs)
    else:
        method = CLOSED_LOOP_LS
        instruments = None  # type: ignore[assignment]
        notes.append("no reference column and controller: the fit is the least-squares equation error, "
                     "biased in closed loop; no loop simulation")

    def fit(effects: list[str], start: StageModel, z=None, rows: slice = est, iterations: int = 1) -> StageFit:
        return fit_stage(u, x, fs, start, free=free, effects=effects, rows=rows, iterations=iterations,
                         instruments=z if z is not None else instruments)

    def force_error(model: StageModel) -> np.ndarray:
        return reg.u[held] - inverse_force(model, StageRegressors(reg.u[held], reg.a[held], reg.v[held]))

    ref_force = max(float(np.sqrt(np.mean(reg.u[held] ** 2))), 1e-300)
    linear = fit([], nominal, iterations=2)
    errors = {"nominal": force_error(nominal), "updated_linear": force_error(linear.model)}
    current, cur_e = linear, errors["updated_linear"]
    accepted: list[str] = []
    findings: list[dict[str, Any]] = []
    tried: list[dict[str, Any]] = []
    lag = max(10, int(0.05 * fs))
    rms_force = float(np.sqrt(np.mean(reg.u[est] ** 2)))  # in input units; times g for newtons
    while True:
        cands = [e for e in STAGE_EFFECTS if e not in accepted and STAGE_AFTER.get(e, e) in accepted + [e]]
        if not cands:
            break
        z = instruments(current.model) if instruments is not None else None  # one loop simulation per round
        base = fit(accepted, current.model, z)  # the F-test compares fits with the same instruments
        trials = []
        for e in cands:
            f = fit(accepted + [e], current.model, z)
            pf, why = fit_refusal(e, base.rss, base.dof, f.rss, f.dof, f.model.coulomb_N)
            if why is not None:
                tried.append({"effect": e, "with": list(accepted), "fit_p_value": pf, "held_out_force_nrmse": None,
                              "refused": why})
                continue
            trials.append((force_error(f.model), e, f, pf))
        if not trials:
            break
        trials.sort(key=lambda t: float(np.sum(t[0] ** 2)))
        first = len(tried)
        for e1, e, _, pf in trials:
            F, ph = held_out_test(cur_e, e1, 1, lag)
            tried.append({"effect": e, "with": list(accepted), "fit_p_value": pf, "held_out_F": F,
                          "held_out_p_value": ph, "held_out_force_nrmse": float(np.sqrt(np.mean(e1**2))) / ref_force})
        best_e, name, best, pf = trials[0]
        ph = tried[first]["held_out_p_value"]
        if not ph < ALPHA:
            tried[first]["refused"] = f"held-out F-test p = {ph:.2g} > {ALPHA:g}"
            break
        fld = STAGE_EFFECTS[name][0]
        spread = _block_spread(fit, accepted + [name], best.model, z, ne - 2)
        value = getattr(best.model, fld)
        std = max(spread.get(fld, 0.0), best.std.get(fld, 0.0))
        if abs(value) < MIN_SIGNIFICANCE * std:
            tried[first]["refused"] = f"coefficient {value:.4g} within {MIN_SIGNIFICANCE} x its std {std:.2g}"
            break
        alike = [{"effect": e} for e1, e, _, _ in trials[1:] if held_out_test(e1, best_e, 1, lag)[1] > ALPHA]
        before, after = (float(np.sqrt(np.mean(v**2))) / ref_force for v in (cur_e, best_e))
        findings.append({"effect": name, "channel": 1, "parameters": {STAGE_KEYS[name]: {"value": value, "std": std}},
                         "residual_before": before, "residual_after": after, "indistinguishable_from": alike,
                         "evidence": (f"the held-out force predicted from the recorded motion errs {100 * before:.2f} % "
                                      f"-> {100 * after:.2f} % of its rms with {name} (held-out F-test p = {ph:.2g}, "
                                      f"fit F-test p = {pf:.2g})")})
        accepted.append(name)
        current, cur_e = best, best_e
    # The final model refined with instruments of its own loop, and its parameters' spread over blocks.
    final = fit(accepted, current.model, iterations=2) if instruments is not None and accepted else current
    errors["final"] = force_error(final.model)
    z_final = instruments(final.model) if instruments is not None else None
    final_spread = _block_spread(fit, accepted, final.model, z_final, ne - 2)
    for fnd in findings:  # values and readings of the final model (all effects fitted together)
        key = fnd["effect"]
        fld = STAGE_EFFECTS[key][0]
        pv = fnd["parameters"][STAGE_KEYS[key]]
        pv["value"] = getattr(final.model, fld)
        pv["std"] = max(pv["std"], final_spread.get(fld, 0.0), final.std.get(fld, 0.0))
        fnd["reading"] = reading(key, final.model, rms_force * final.model.input_gain_N_per_unit)
        if key == "coulomb_asymmetry":
            fnd["parameters"]["forward_N"] = {"value": final.model.coulomb_N + final.model.coulomb_asymmetry_N}
            fnd["parameters"]["backward_N"] = {"value": final.model.coulomb_N - final.model.coulomb_asymmetry_N}
    lin_spread = _block_spread(fit, [], linear.model, instruments(linear.model) if instruments is not None else None, ne - 2)
    params = {}
    for nm in free:
        params[nm] = {"nominal": getattr(nominal, nm), "updated": getattr(linear.model, nm),
                      "std": max(linear.std.get(nm, 0.0), lin_spread.get(nm, 0.0)), "final": getattr(final.model, nm),
                      "final_std": max(final.std.get(nm, 0.0), final_spread.get(nm, 0.0))}
    force = {k: {"rms": float(np.sqrt(np.mean(e**2))), "nrmse": float(np.sqrt(np.mean(e**2))) / ref_force,
                 "mean": float(np.mean(e))} for k, e in errors.items()}
    models = {"nominal": nominal, "updated_linear": linear.model, "final": final.model}
    position = _position_scores(models, loop, r, x, fs, ne) if (r is not None and loop is not None) else None
    unit = (rec.meta.get("units") or {}).get(drive_column(rig), "")
    doc: dict[str, Any] = {
        "format": "avis-diagnosis/1", "kind": "rig", "rig_kind": "stage", "rig": rig.name, "recording": rec.path,
        "config": rig.path,
        "channel": {"input": drive_column(rig), "output": rig.output_column, "reference": rig.reference_column},
        "fit_method": method, "notes": notes, "controller_check": controller_check,
        "residual": {"nominal": force["nominal"]["nrmse"], "parameters_updated": force["updated_linear"]["nrmse"],
                     "final": force["final"]["nrmse"],
                     "metric": ("held-out force error: the recorded controller output minus the force the model predicts "
                                "from the recorded motion (m x'' + friction(x'), over g; central differences of the "
                                "encoder), rms over the rms of the recorded output, last third of the record")},
        "parameters": params, "findings": findings, "candidates_tried": tried, "unexplained": [],
        "held_out": {"held_out_s": [ne / fs, n / fs], "force": force, "force_unit": unit, "position": position},
        "final_model": {"format": "avis-stage-model/1", **asdict(final.model),
                        "controller": asdict(loop) if loop is not None else None, "sample_rate_hz": fs},
    }
    doc["verdict"] = verdict(doc)
    out = RigDiagnosis(doc, rec.t[ne:], x[ne:], {}, {}, None, fs)
    out.elapsed_s = time.perf_counter() - t0
    doc["elapsed_s"] = out.elapsed_s
    return out


def _block_spread(fit, effects: list[str], start: StageModel, z, rows: int) -> dict[str, float]:
    """Standard deviation of each fitted field from refits on BLOCKS blocks of the estimation rows."""
    b = rows // BLOCKS
    vals: dict[str, list[float]] = {}
    for i in range(BLOCKS):
        f = fit(effects, start, z, rows=slice(i * b, (i + 1) * b))
        for nm in f.fitted:
            vals.setdefault(nm, []).append(getattr(f.model, nm))
    return {nm: float(np.std(v, ddof=1) / np.sqrt(len(v))) for nm, v in vals.items()}


def _position_scores(models: dict[str, StageModel], loop: Loop, r: np.ndarray, x: np.ndarray, fs: float,
                     ne: int) -> dict[str, Any]:
    """Each model simulated in its loop from the recorded reference over the held-out part (a second of
    warm-up from the recorded position at rest): position error in metres and against the servo error."""
    a = max(0, ne - int(fs))
    servo = float(np.sqrt(np.mean((r[ne:] - x[ne:]) ** 2)))
    out: dict[str, Any] = {"servo_error_rms_m": servo, "warmup_samples": ne - a,
                           "metric": ("rms of measured minus simulated position over the held-out part, the model in "
                                      "its PD loop driven by the recorded reference; nrmse is over the rms of the "
                                      "recorded servo error r - x")}
    for name, m in models.items():
        run = simulate_loop(m, loop, r[a:], fs, substeps=SUBSTEPS, x0=float(x[a]))
        e = x[ne:] - run.x[ne - a:]
        rms = float(np.sqrt(np.mean(e**2)))
        out[name] = {"rms_m": rms, "nrmse": rms / max(servo, 1e-300), "mean_m": float(np.mean(e))}
    return out


def verdict(doc: dict[str, Any]) -> str:
    """The report's first paragraph for a stage."""
    parts = []
    upd = ", ".join(f"{k} {v['nominal']:.5g} -> {v['updated']:.5g} +- {v['std']:.2g}" for k, v in doc["parameters"].items())
    method = "instrumental variables from the recorded reference" if doc["fit_method"] == INSTRUMENTAL else \
        "least squares (closed loop, no instrument: biased)"
    parts.append(f"Stage recorded in closed loop, fitted by {method}. Updated linear parameters: {upd}.")
    if doc["findings"]:
        parts.append("The linear stage is missing: " + "; ".join(f"{f['effect']} ({f['reading']})" for f in doc["findings"])
                     + ".")
    else:
        parts.append("No friction effect or force offset improves the held-out force prediction significantly.")
    f = doc["held_out"]["force"]
    parts.append(f"Held-out force predicted from the recorded motion: error {100 * f['nominal']['nrmse']:.2f} % nominal, "
                 f"{100 * f['updated_linear']['nrmse']:.2f} % updated linear, {100 * f['final']['nrmse']:.2f} % final.")
    pos = doc["held_out"]["position"]
    check = doc.get("controller_check")
    if check is not None and not check["ok"]:
        parts.append(f"The rig file's controller does not reproduce the recorded output ({100 * check['relative_rms']:.3g} % "
                     "rms): the position scores below simulate another loop than the one that ran.")
    if pos is not None:
        parts.append(f"Simulated in its loop from the reference, the final model's position errs "
                     f"{1e6 * pos['final']['rms_m']:.3g} um rms ({100 * pos['final']['nrmse']:.1f} % of the servo error "
                     f"{1e6 * pos['servo_error_rms_m']:.3g} um; updated linear {1e6 * pos['updated_linear']['rms_m']:.3g} um, "
                     f"nominal {1e6 * pos['nominal']['rms_m']:.3g} um).")
    return " ".join(parts)
