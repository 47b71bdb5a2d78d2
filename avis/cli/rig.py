"""``avis identify`` and ``avis diagnose`` for a rig configuration (``avis-rig/1``).

:mod:`avis.cli.identify` and :mod:`avis.cli.diagnose` hand over here when ``--config`` names a
rig file. ``identify`` estimates the rig's FRF (the best linear approximation when the input
repeats, else Welch's H1) and fits the seed's rig model to it (:mod:`rigs`, sections 4.2 and
4.3); ``diagnose`` runs :mod:`avis.tools.diagnosis.rig` and writes the same avis-diagnosis/1
document and report as the table's diagnosis.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from avis.atomic import write_json_atomic, write_text_atomic
from avis.cli.common import CommandError, fail, to_jsonable, write_json

#: Rig fit name -> key of the rig file it updates.
SINGLE_MOUNT_KEYS = {"m": "mass_kg", "k": "spring_stiffness_N_per_m", "ka": "actuator_stiffness_N_per_m",
                     "Da": "actuator_damping_Ns_per_m", "gain": "input_gain_N_per_unit"}
ACTUATOR_KEYS = {"ma": "moving_mass_kg", "ka": "stiffness_N_per_m", "da": "damping_Ns_per_m",
                 "C2": "force_constant_N_per_A", "C1": "back_emf_V_s_per_m", "R": "resistance_ohm",
                 "L": "inductance_H"}


def _load(args: argparse.Namespace):
    from avis.config import ConfigError, load_rig
    from avis.tools.diagnosis.rig_model import read_rig_recording

    try:
        rig = load_rig(args.config)
    except ConfigError as exc:
        raise CommandError(str(exc)) from None
    path = getattr(args, "data", None) or getattr(args, "recording")
    return rig, read_rig_recording(path, rig, CommandError)


def run_identify(args: argparse.Namespace) -> int:
    """``avis identify REC.csv --config RIG.yaml``."""
    from avis.config import ConfigError
    from avis.config.rewrite import updated_payload_text
    from avis.tools.diagnosis.rig_frf import calibration, drive_column, fit_rig_frf, rig_frf

    try:
        rig, rec = _load(args)
        u = rec[drive_column(rig)] * calibration(rec, drive_column(rig), CommandError)
        y = rec[rig.output_column] * calibration(rec, rig.output_column, CommandError)
    except CommandError as exc:
        return fail(str(exc))
    frf = rig_frf(u, y, rec.sample_rate_hz)
    if frf["freqs_hz"].size < 8:
        return fail(f"{rec.path}: only {frf['freqs_hz'].size} excited lines; the rig fit needs a broadband input")
    try:
        fit, frf_model, _ = fit_rig_frf(rig, frf)
    except ValueError as exc:
        return fail(f"{rig.path}: {exc}")
    keys = SINGLE_MOUNT_KEYS if rig.kind == "single_mount" else ACTUATOR_KEYS
    res = fit.fit
    worse = res.residual_after > res.residual_before
    doc: dict[str, Any] = {
        "format": "avis-identify/1", "kind": "rig", "rig": rig.name, "data": str(args.data), "config": rig.path,
        "frf": {k: v for k, v in frf.items() if k not in ("freqs_hz", "H", "std")} |
               {"band_hz": [float(frf["freqs_hz"].min()), float(frf["freqs_hz"].max())],
                "lines": int(frf["freqs_hz"].size)},
        "parameters": {keys[n]: {"nominal": float(res.values0[i]), "updated": fit.values[n], "std": fit.std[n]}
                       for i, n in enumerate(fit.names)},
        "misfit": {"before": res.residual_before, "after": res.residual_after, "chi2_after": res.chi2_after},
        "kept_start_values": worse,
    }
    if getattr(fit, "coil_pole_detected", False):
        doc["coil_pole_hz"] = fit.params.coil_pole_hz
    if worse:
        doc["parameters"] = {k: {**v, "updated": v["nominal"]} for k, v in doc["parameters"].items()}
    try:
        if getattr(args, "validate", None):
            from avis.tools.diagnosis.rig_model import validate_identified

            doc["validation"] = validate_identified(rig, fit.params, frf_model, u, y, args.validate, CommandError)
        if args.write_config:
            if worse:
                raise CommandError("refusing --write-config: the fit did not improve on the start values")
            changes = {f"{rig.kind}.{keys[n]}": fit.values[n] for n in fit.names}
            note = f"updated by avis identify from {Path(args.data).name}"
            write_text_atomic(args.write_config, updated_payload_text(rig, changes, note))
            doc["written_config"] = str(args.write_config)
        if args.json:
            write_json(doc, args.json)  # '-': stdout
    except (CommandError, ConfigError) as exc:
        return fail(str(exc))
    except OSError as exc:
        return fail(f"cannot write: {exc}")
    if args.json != "-":
        print(f"rig {rig.name} ({rig.kind}), FRF by {frf['method']} on {doc['frf']['lines']} lines "
              f"{doc['frf']['band_hz'][0]:.4g}-{doc['frf']['band_hz'][1]:.4g} Hz")
        for k, v in doc["parameters"].items():
            print(f"  {k:32s} {v['nominal']:12.6g} -> {v['updated']:12.6g} +- {v['std']:.3g}")
        print(f"  misfit {100 * res.residual_before:.2f} % -> {100 * res.residual_after:.2f} %"
              + (" (worse: start values kept)" if worse else ""))
        if res.chi2_after > 3:
            print(f"  chi^2 per degree of freedom {res.chi2_after:.3g} (about 1 for a model that explains the FRF to its "
                  "noise): the linear rig model does not explain these data")
        v = doc.get("validation")
        if v is not None:
            from avis.tools.diagnosis.rig_model import with_unit

            print(f"  on {Path(v['recording']).name} (not used for the fit): " +
                  (f"simulation error rms {with_unit(v['rms'], v['unit'])}, NRMSE {100 * v['nrmse']:.2f} %"
                   if "rms" in v else f"FRF misfit {100 * v['misfit']:.2f} %"))
        if frf.get("nonlinear"):
            print("  the output holds distortion well above the noise at non-excited lines: the rig is not linear "
                  "(avis diagnose names the effect)")
    return 0


def run_diagnose(args: argparse.Namespace) -> int:
    """``avis diagnose REC.csv --config RIG.yaml [--json OUT.json | --json -] [--report DIR]``."""
    import sys

    from avis.config import ConfigError, load_rig
    from avis.tools.diagnosis.diagnose import DiagnosisError, diagnose_rig

    to_stdout = args.json == "-"
    out_json = Path(args.json) if args.json and not to_stdout else None
    if out_json is not None and out_json.exists() and out_json.is_dir():
        return fail(f"--json {out_json}: is a directory")
    try:
        rig = load_rig(args.config)
        diag = diagnose_rig(args.recording, rig, validate=getattr(args, "validate", None))
    except (ConfigError, DiagnosisError) as exc:
        return fail(str(exc))
    index = None
    try:  # the JSON lands last, and whole: a failed report leaves no JSON that claims one
        if args.report:
            from avis.tools.plots.rig_report import write_rig_report

            index = write_rig_report(diag, args.report, getattr(args, "report_format", "html"))
        if out_json is not None:
            write_json_atomic(out_json, diag.json)
    except OSError as exc:
        return fail(f"cannot write the diagnosis: {exc}")
    if to_stdout:  # the document alone on stdout, so it can be piped
        json.dump(to_jsonable(diag.json), sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif not args.quiet:
        print(diag.json["verdict"])
        written = [str(p) for p in (out_json, index) if p is not None]
        print(("wrote " + " and ".join(written) + " " if written else "") + f"({diag.elapsed_s:.1f} s)")
    return 0


def run_simulate(args: argparse.Namespace) -> int:
    """``avis simulate --config RIG.yaml --model FINAL.json --input REC.csv --out SIM.csv``."""
    import numpy as np

    from avis.config import ConfigError, load_rig
    from avis.recording import write_recording
    from avis.tools.diagnosis.rig_model import simulate_recording, with_unit

    if not args.input:
        return fail("--model needs --input REC.csv: the recording whose input column drives the model")
    try:
        rig = load_rig(args.config) if args.config else None
        sim = simulate_recording(args.model, args.input, rig, error=CommandError)
    except (ConfigError, CommandError) as exc:
        return fail(str(exc))
    out_col = sim["output"] if sim["output"] != sim["input"] else "y_sim"
    try:
        path = write_recording(args.out, ["t", sim["input"], out_col], np.column_stack([sim["t"], sim["u"], sim["y"]]),
                               1.0 / float(np.median(np.diff(sim["t"]))),
                               {"excitation": [sim["input"]], "simulated_by": str(args.model)})
    except OSError as exc:
        return fail(f"cannot write {args.out}: {exc.strerror or exc}")
    print(f"wrote {path}: {out_col} simulated from {sim['input']} of {args.input}")
    for name, s in sim["scores"].items():
        where = ("the diagnosis's held-out window" if name == "held_out" else "the whole record after the warm-up")
        print(f"  error over {where} (samples {s['start_sample']}-{s['stop_sample']}): rms "
              f"{with_unit(s['rms'], sim['unit'])}, NRMSE {100 * s['nrmse']:.3f} %, mean {with_unit(s['mean'], sim['unit'])}")
    return 0
