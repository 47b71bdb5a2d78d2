"""``avis identify``: FRFs and model updating from a recording or a UFF file (seed section 5).

    avis identify REC.csv|FRF.uff --config FILE [--json OUT] [--report DIR] [--write-config NEW.yaml]
                  [--params k,ka,Da] [--band LO,HI] [--nperseg N] [--sampling auto|continuous|zoh]
                  [--sensor average|point] [--timing-offset SAMPLES|fit]
                  [--weights coherence|relative|uniform] [--uff-out FRF.uff]

Prints the updated parameters with their standard deviations, the measurement chain (sampling
convention and timing offset between commands and readings: fitted for a recording unless the
sidecar or the command line states it) and the fit improvement; writes
the plots (measured vs nominal vs updated FRFs, magnitude and phase as the seed's Fig. 12) and,
on request, the payload YAML with the updated values (original text, comments kept). Exit
status 0 on success, 2 for unusable input with a message naming the file, line and column.
"""
from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

import numpy as np

from avis.config import ConfigError

from avis.cli.common import CommandError, add_config_argument, busy, fail, load_config, output_dir, write_json

def _pair(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI in Hz, got {text!r}") from None
    if not 0 <= lo < hi:
        raise argparse.ArgumentTypeError(f"expected 0 <= LO < HI, got {text!r}")
    return lo, hi


def _offset(text: str) -> float | str:
    if text.strip() == "fit":
        return "fit"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of samples or 'fit', got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"the timing offset must be finite, got {text!r}")
    return v


def _chain(args: argparse.Namespace, frf, stats) -> tuple[str, float | str]:
    """(sensor sampling, timing offset) from the command line, else the sidecar, else the defaults:
    average sampling, and the offset fitted where the FRFs come from a recording."""
    meta = getattr(stats, "meta", None) or {}
    sensor = args.sensor
    if sensor is None:
        adc = meta.get("adc")
        sensor = "point" if adc == "point" else "average"
    offset = args.timing_offset
    if offset is None:
        stated = meta.get("timing_offset_samples")
        if isinstance(stated, (int, float)) and not isinstance(stated, bool) and math.isfinite(stated):
            offset = float(stated)
        else:
            sampled = frf.sample_rate_hz is not None and args.sampling != "continuous"
            offset = "fit" if sampled else 0.0
    return sensor, offset


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("data", metavar="REC.csv|FRF.uff", help="a recording (with REC.yaml beside it) or a UFF 58 file")
    add_config_argument(parser, from_recording=True)
    parser.add_argument("--json", metavar="OUT", default=None, help="write the result as JSON to OUT ('-' for stdout)")
    parser.add_argument("--report", metavar="DIR", default=None, help="write the report here: one self-contained index.html (images inline), PNGs beside")
    parser.add_argument("--write-config", metavar="NEW.yaml", default=None,
                        help="write the payload file with the updated values (comments kept)")
    parser.add_argument("--params", default="k,ka,Da",
                        help="parameters to update, from k, ka, Da, m, Jxx, Jyy, com_x, com_y (default k,ka,Da)")
    parser.add_argument("--band", type=_pair, default=(1.0, 100.0), metavar="LO,HI",
                        help="frequency band of the fit [Hz] (default 1,100)")
    parser.add_argument("--nperseg", type=int, default=None, help="Welch segment length (default ~0.12 Hz lines)")
    parser.add_argument("--sampling", choices=("auto", "continuous", "zoh"), default="auto",
                        help="model of the data: sampled (recordings) or continuous (analyser data); default auto")
    parser.add_argument("--sensor", choices=("average", "point"), default=None,
                        help="how the recording's readings were sampled: mean over the interval (integrating ADC, "
                             "the simulated plant) or at the instant (default: the sidecar's adc, else average)")
    parser.add_argument("--timing-offset", type=_offset, default=None, metavar="SAMPLES|fit",
                        help="timing offset between commands and readings [samples] (converter latency; -0.5: "
                             "readings at the instant the command acts), held, or 'fit' (default: the sidecar's "
                             "timing_offset_samples, else fitted for a recording)")
    parser.add_argument("--weights", choices=("coherence", "relative", "uniform"), default="coherence",
                        help="residual weighting (default coherence: 1 / sigma from coherence and averages)")
    parser.add_argument("--uff-out", metavar="FRF.uff", default=None, help="also write the measured FRFs as UFF 58")
    parser.add_argument("--mat-out", metavar="FRF.mat", default=None,
                        help="also write the measured FRFs as a MATLAB file (f_hz, H, H_std, coherence, names)")
    parser.add_argument("--validate", metavar="REC2.csv", default=None,
                        help="rig files: also score the identified rig on this second recording of it")
    parser.add_argument("--report-format", choices=("html", "md"), default="html",
                        help="report as one self-contained HTML file (default) or Markdown with PNGs beside it")


def _load_data(path: str, args: argparse.Namespace):
    """(FrfEstimate, transmissibility or None, column stats or None) from a CSV recording or a UFF file.

    A CSV recording is streamed from disk block by block (tools.identification.streaming): the
    memory used does not grow with the recording's length.
    """
    from avis.recording import RecordingError
    from avis.tools.identification.streaming import column_stats, frf_from_csv, transmissibility_from_csv
    from avis.tools.identification.uff import UffError, read_uff

    p = Path(path)
    if p.suffix.lower() in (".uff", ".unv"):
        try:
            return read_uff(p), None, None
        except UffError as exc:
            raise CommandError(str(exc)) from None
    try:
        stats = column_stats(p)
    except RecordingError as exc:
        raise CommandError(str(exc)) from None
    u_names, y_names = [f"u{j}" for j in range(1, 5)], [f"y{j}" for j in range(1, 5)]
    if not (stats.has_all(u_names) and stats.has_all(y_names)):
        raise CommandError(f"{p}: needs columns u1..u4 and y1..y4 (has {', '.join(stats.columns)})")
    closed = stats.meta.get("mode") == "closed_loop"
    if closed and not stats.has_all([f"e{j}" for j in range(1, 5)]):
        raise CommandError(f"{p}: closed-loop recording without e1..e4: feedback biases the FRFs; record the "
                           "injected excitation or identify in open loop")
    plan = stats.meta.get("excitation_plan")
    idle = [c for c in u_names if not stats.std_of(c) > 0]
    if idle:
        raise CommandError(f"{p}: column(s) {', '.join(idle)} carry no excitation; the 4 x 4 FRF matrix needs "
                           "all four actuators driven (simultaneously by uncorrelated signals, or one after another)")
    try:
        if isinstance(plan, dict) and plan.get("kind") in ("multisine", "sweep"):
            # The runtime's Hadamard blocks: the block estimator on the whole excitation (minutes
            # of data at most, read at once); in closed loop u and y both locked to e.
            from avis.recording import read_recording
            from avis.tools.identification.context import frf_for_recording

            frf = frf_for_recording(read_recording(p, si=True))
        else:
            frf = frf_from_csv(p, stats, nperseg=args.nperseg)
    except (ValueError, RecordingError) as exc:
        raise CommandError(f"{p}: {exc}") from None
    T = None
    b_names = [f"b{j}" for j in range(1, 5)]
    if stats.has_all(b_names) and max(stats.std_of(c) for c in b_names) > 0:
        try:
            T = transmissibility_from_csv(p, stats, with_forces=not closed, nperseg=args.nperseg)
        except ValueError:
            T = None  # floor too quiet or too short: the FRFs still stand
    return frf, T, stats


def _report(args, cfg, frf, T, result, source: str) -> dict[str, str]:
    from avis.plant import transmissibility
    from avis.tools.plots import identification_report as rep

    out = output_dir(args.report)
    sel = frf.select((float(result.freqs_hz[0]), float(result.freqs_hz[-1])))
    models = {"nominal": result.H_before, "updated": result.H_after}
    figs = {
        "Amplitude and phase, first column of G (cf. seed Fig. 12)": rep.plot_fig12(sel, models, out / "fig12_style.png").name,
        "All 16 FRFs, magnitude": rep.plot_frf_grid(sel, models, out / "frf_magnitude.png", "magnitude").name,
        "All 16 FRFs, phase": rep.plot_frf_grid(sel, models, out / "frf_phase.png", "phase").name,
        "Coherence": rep.plot_coherence(sel, out / "coherence.png").name,
        "Misfit per FRF before and after updating": rep.plot_misfit(result.per_frf_before, result.per_frf_after,
                                                                    out / "misfit.png", sel.input_names,
                                                                    sel.output_names).name,
    }
    if T is not None:
        Ts = T.select((max(1.0, float(result.freqs_hz[0])), float(result.freqs_hz[-1])))
        curves = {"nominal": transmissibility(result.params0, Ts.freqs_hz), "updated": transmissibility(result.params, Ts.freqs_hz)}
        figs["Measured transmissibility"] = rep.plot_measured_transmissibility(Ts, curves, out / "transmissibility.png").name
    from avis.tools.plots.document import Report, Table, write_html, write_markdown

    rows = []
    for n in result.names:
        v0, v, s = result.values0[n], result.values[n], result.std[n]
        rows.append((n, f"{v0:.6g}", f"{v:.6g}", f"{s:.2g}", f"{100 * (v - v0) / v0:+.2f} %" if v0 else "n/a"))
    changes = ", ".join(f"{r[0]} {r[4]}" for r in rows)
    verdict = (f"Model updating of {', '.join(result.names)}: {changes}; misfit {100 * result.residual_before:.2f} % "
               f"nominal -> {100 * result.residual_after:.2f} % updated, chi^2 per degree of freedom "
               f"{result.chi2_before:.3g} -> {result.chi2_after:.3g} (about 1: the model explains the data down to "
               "the noise).")
    report = Report(
        title="avis identify: model updating report", verdict=verdict,
        ok=bool(result.residual_after <= result.residual_before),
        paragraphs=(f"Data: {source}; payload {cfg.name} ({cfg.path}).",
                    f"Fit over {result.freqs_hz[0]:.3g}-{result.freqs_hz[-1]:.4g} Hz, {result.freqs_hz.size} lines, "
                    f"{frf.n_averages:.1f} effective averages. Misfit: RMS over the FRFs of the coherence-weighted "
                    "error relative to each FRF's level."),
        tables=(Table("Parameters", ("parameter", "start", "updated", "std", "change"), rows),),
        figures=tuple((out / fname, caption) for caption, fname in figs.items()))
    if getattr(args, "report_format", "html") == "md":
        index = write_markdown(out / "index.md", report)
    else:
        index = write_html(out / "index.html", report)
    return {k: str(out / v) for k, v in figs.items()} | {"index": str(index)}


def _payload(args: argparse.Namespace, rec, frf):
    """The payload to identify against (the recording's own unless --config overrides it),
    refused when the data's mass line says it is another payload."""
    from avis.tools.identification.context import RecordingPayload, mass_line_check, payload_for_recording

    if rec is None:
        cfg = load_config(args)
        payload = RecordingPayload(cfg.table, cfg.name, f"--config {cfg.path}", cfg)
    else:
        payload = payload_for_recording(rec.meta, args.config, rec.path)
    check = mass_line_check(frf, payload, sampling=args.sampling)
    if not check.passed:
        raise CommandError(f"{args.data}: {check.message}")
    if payload.cfg is None and (args.write_config or args.report):
        raise CommandError(f"{args.data}: the payload comes from the sidecar's parameters, there is no payload file "
                           "to update or report on; pass --config FILE")
    return payload


def run(args: argparse.Namespace) -> int:
    from avis.config import is_rig_file

    if is_rig_file(args.config):  # a rig configuration (avis-rig/1): one input, one output
        from avis.cli.rig import run_identify

        return run_identify(args)
    if getattr(args, "validate", None):
        return fail("--validate scores a rig model on a second recording: it needs a rig file (avis-rig/1) as --config")
    try:
        with busy(f"reading {Path(args.data).name}", quiet=bool(args.json == "-")):
            frf, T, rec = _load_data(args.data, args)
        payload = _payload(args, rec, frf)
    except CommandError as exc:
        return fail(str(exc))
    cfg = payload.cfg
    from avis.tools.identification.updating import update_parameters

    names = tuple(n.strip() for n in args.params.split(",") if n.strip())
    sensor, offset = _chain(args, frf, rec)
    try:
        with busy("updating the model", quiet=bool(args.json == "-")):
            result = update_parameters(frf, payload.table, names=names, band_hz=args.band, weights=args.weights,
                                       sampling=args.sampling, sensor=sensor, timing_offset=offset)
    except ValueError as exc:
        return fail(f"{args.data}: {exc}")
    doc = {
        "format": "avis-identify/1",
        "data": str(args.data),
        "config": payload.path,
        "payload": payload.name,
        "payload_source": payload.source,
        "frf": {"output_kind": frf.output_kind, "n_averages": frf.n_averages,
                "resolution_hz": float(frf.freqs_hz[1] - frf.freqs_hz[0]) if frf.freqs_hz.size > 1 else None,
                "sample_rate_hz": frf.sample_rate_hz,
                "median_multiple_coherence": float(np.median(frf.select(args.band).multiple_coherence))},
        **result.summary(),
        "sensor": sensor,
    }
    try:
        if T is not None:
            from avis.plant import db

            Ts = T.select(args.band)
            k = int(np.argmax(np.abs(Ts.H[:, 0, 0])))
            doc["transmissibility"] = {"peak_hz": float(Ts.freqs_hz[k]), "peak_db": float(db(Ts.H[k, 0, 0])),
                                       "median_coherence": float(np.median(Ts.multiple_coherence))}
        if args.uff_out:
            from avis.tools.identification.uff import write_uff

            doc["uff"] = str(write_uff(args.uff_out, frf, description=f"avis identify {Path(args.data).name}"))
        if args.mat_out:
            from avis.tools.identification.frf_mat import write_frf_mat

            doc["mat"] = str(write_frf_mat(args.mat_out, frf))
        if args.report:
            with busy("writing the report", quiet=bool(args.json == "-")):
                doc["report"] = _report(args, cfg, frf, T, result, str(args.data))
        if args.write_config:
            from avis.tools.identification.checks import failed_checks
            from avis.tools.identification.payload_update import write_updated_config

            bad = failed_checks(result)
            if bad:  # a fit that failed its own checks is never written into a payload file
                raise CommandError(f"{args.data}: refusing to write {args.write_config}: " + "; ".join(bad))
            doc["written_config"] = str(write_updated_config(cfg, result, args.write_config, str(args.data)))
    except (CommandError, ConfigError) as exc:
        return fail(str(exc))
    except OSError as exc:
        return fail(f"cannot write output: {exc}")
    if args.json:
        try:
            if write_json(doc, args.json) is None:  # '-': the document alone on stdout
                return 0
        except CommandError as exc:
            return fail(str(exc))
    _print(doc, result)
    return 0


def _print(doc: dict, result) -> None:
    print(f"avis identify {doc['data']}: payload {doc['payload']}, {doc['frf']['output_kind']} FRFs, "
          f"{doc['frf']['n_averages']:.1f} averages, fit {doc['band_hz'][0]:.3g}-{doc['band_hz'][1]:.4g} Hz "
          f"({doc['n_lines']} lines)")
    print(f"  {'parameter':<30s} {'start':>11s} {'updated':>11s} {'std':>9s} {'change':>8s}")
    for n, v in doc["parameters"].items():
        change = f"{100 * (v['updated'] - v['start']) / v['start']:+7.2f}%" if v["start"] else "     n/a"
        print(f"  {n + ' (' + v['field'] + ')':<30s} {v['start']:11.5g} {v['updated']:11.5g} {v['std']:9.2g} {change}")
    r = doc["residual"]
    print(f"  misfit {100 * r['before']:.2f} % -> {100 * r['after']:.2f} %, chi^2/dof {r['chi2_before']:.3g} -> "
          f"{r['chi2_after']:.3g}{'' if doc['converged'] else '  (solver did not converge)'}")
    off = doc["timing_offset_samples"]
    how = (f"fitted, +- {off['std']:.2g}" if off["fitted"] and not doc["kept_start"] else
           "kept at the start" if off["fitted"] else "held")
    print(f"  measurement chain: {doc['sensor']} sampling, timing offset {off['value']:+.3f} samples ({how})")
    for why in doc.get("failed_checks", []):
        print(f"  WARNING: {why}")
    if len(result.names) > 1:
        c = np.asarray(doc["correlation"]["matrix"])
        worst = max(((abs(c[i, j]), i, j) for i in range(len(c)) for j in range(i + 1, len(c))), default=None)
        if worst:
            print(f"  strongest correlation: {result.names[worst[1]]}/{result.names[worst[2]]} "
                  f"{c[worst[1], worst[2]]:+.2f}")
    if "transmissibility" in doc:
        t = doc["transmissibility"]
        print(f"  measured transmissibility: peak {t['peak_db']:+.1f} dB at {t['peak_hz']:.2f} Hz")
    if "report" in doc:
        print(f"  report: {doc['report']['index']}")
    if "written_config" in doc:
        print(f"  wrote {doc['written_config']}")
