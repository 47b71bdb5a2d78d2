"""``avis design``: design and check every controller for a payload at the loop rate.

Prints margins, closed-loop poles and transmissibility figures of every registered design
(avis.controllers.registry: loop shaping, observer + pole placement and LQG built in) on the sampled loop (ZOH + one sample of delay), writes the
seed's Fig. 13 (passive and controlled transmissibility on one plot) and says where, and the
objectives of :mod:`avis.controllers.objectives` each design achieves against issue 16's targets
(disk margins, robust stability over the uncertainty set, force budgets). Exit status 0 when
every design passes its checks, 2 otherwise (each failure is named).

``--tune`` runs :func:`avis.controllers.tuning.tune_loop_shaping` for the payload instead, prints
the design chosen, what it achieves and the Pareto front it was chosen from, plots passive, the
payload file's design and the tuned one, and with ``--write`` puts the tuned values into the
payload file's ``controllers.loop_shaping`` section. Exit status 0 when the tuned design meets
every target, 1 when it is usable (margins, robust stability and force budgets hold) but misses
a performance target (said on stderr; still written), 2 when nothing usable came out (not
written). With ``--scheduler``/``--workers`` (or ``DASK_SCHEDULER_ADDRESS`` set) each generation's
candidates are evaluated at once on dask.distributed (docs/batch.md).

``--certify N`` certifies every design on the uncertainty set's members, their pairs and N
random plants on dask.distributed (:mod:`avis.cli.certify`).
"""
from __future__ import annotations

import argparse
import contextlib
import sys
from typing import Any

import numpy as np

from avis.cli.common import (
    CommandError, add_config_argument, add_json_argument, add_output_argument, fail, json_to_stdout, load_config,
    output_dir, print_json, write_json,
)
from avis.jsonable import to_jsonable


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    parser.add_argument("--rate", metavar="HZ", type=float, default=None,
                        help="loop rate [Hz] (default: the payload's runtime.rate_hz)")
    add_json_argument(parser, "the design report (with --tune: the tuning summary)", bare=True)
    parser.add_argument("--tune", action="store_true",
                        help="tune the loop shaping for this payload (3-15 min on a 2-core VM) instead of checking the file's")
    parser.add_argument("--write", action="store_true", help="with --tune: write the tuned values into the payload file")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the search (--tune) or of the random plants (--certify); default 0")
    parser.add_argument("--generations", type=int, default=40,
                        help="with --tune: generations of each differential-evolution run (default 40)")
    parser.add_argument("--certify", metavar="N", type=int, default=None,
                        help="certify every design on the uncertainty set: its members, every pair of them and N "
                             "random plants (seed --seed); exit 1 when any plant fails")
    parser.add_argument("--max-peak-db", metavar="DB", type=float, default=None,
                        help="with --certify: a plant also fails when the transmissibility peak exceeds DB")
    from avis.cli.batch_options import add_batch_arguments

    add_batch_arguments(parser, "with --tune or --certify: run the candidates or plants")
    add_output_argument(parser)


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args)
    except CommandError as exc:
        return fail(str(exc))
    from avis.controllers import DesignError, design_controllers
    from avis.tools.plots.controllers import plot_design_transmissibility, plot_loop_gains

    rate = args.rate if args.rate is not None else float(cfg.section("runtime")["rate_hz"])
    if args.write and not args.tune:
        return fail("--write needs --tune")
    if args.tune and args.certify is not None:
        return fail("--tune and --certify are separate runs: give one")
    if args.tune:
        return _run_tune(args, cfg, rate)
    if args.certify is not None:
        from avis.cli.certify import run_certify

        return run_certify(args, cfg, rate)
    try:
        designs = design_controllers(cfg, rate_hz=rate)
    except DesignError as exc:
        return fail(f"cannot design controllers: {exc}")
    from avis.controllers.noise_force import sensor_noise_from_config
    from avis.controllers.objectives import Targets, design_objectives
    targets = Targets()
    objectives = design_objectives(designs, cfg.table, float(cfg.section("actuators")["force_limit_N"]),
                                   targets=targets, sensor_noise=sensor_noise_from_config(cfg.section("sensors")))
    curves = {"passive": designs.passive}
    from avis.controllers.registry import entry

    labels = {name: entry(name).label for name in designs.names}  # every registered design, at call time
    for name in designs.names:
        d = designs[name]
        if d.analysis is not None:
            curves[labels[name] + ("" if d.ok else " FAILED")] = d.analysis.transmissibility
    png = output_dir(args.out) / f"design_{cfg.name}_{int(round(rate))}hz_transmissibility.png"
    shown = designs.freqs_hz >= 0.1  # the analysis grid reaches lower, for the margins
    curves = {k: v[shown] for k, v in curves.items()}
    plot_design_transmissibility(designs.freqs_hz[shown], curves, png,
                                 title=f"Closed-loop transmissibility, payload '{cfg.name}', {rate:g} Hz loop "
                                       f"(ZOH + 1 sample delay)")
    loops, margins = {}, {}
    for name in designs.names:
        a = designs[name].analysis
        if a is not None:
            loops[labels[name]] = a.loop_gain[shown, 0]
            m = a.loop_at_a_time[0]
            margins[labels[name]] = (m.gain_margin_db, m.phase_margin_deg)
    png_loops = png.with_name(f"design_{cfg.name}_{int(round(rate))}hz_loop1.png")
    plot_loop_gains(designs.freqs_hz[shown], loops, png_loops, margins=margins,
                    title=f"Loop 1 broken at actuator 1, other loops closed, payload '{cfg.name}', {rate:g} Hz")
    report = dict(designs.report)
    report["designs"] = {k: dict(v) for k, v in report["designs"].items()}
    for name, o in objectives.items():
        report["designs"][name]["objectives"] = to_jsonable(o.summary(targets))
    report["config"] = cfg.path
    report["plot"] = str(png)
    report["plot_loop_gain"] = str(png_loops)
    if json_to_stdout(args):
        print_json(report)
        return 0 if designs.ok else 2
    _print_text(report)
    print(f"wrote {png}")
    print(f"wrote {png_loops}")
    if args.json:
        print(f"wrote {write_json(report, args.json)}")
    if not designs.ok:
        bad = [n for n in designs.names if not designs[n].ok]
        for n in bad:
            print(f"avis: error: design '{n}' failed: " + "; ".join(designs[n].failures), file=sys.stderr)
        return 2
    return 0


def _print_text(r: dict) -> None:
    print(f"payload {r['payload']} ({r['config']}), loop rate {r['rate_hz']:g} Hz, "
          f"sampled loop with zero-order hold and one sample of delay")
    if "passive" in r:
        print(f"passive: peak {r['passive']['peak_db']:+.2f} dB at {r['passive']['peak_hz']:.2f} Hz")
    for name, d in r["designs"].items():
        status = "OK" if d["ok"] else "FAILED"
        print(f"\n{name}: {status}" + (f" ({d.get('n_states')} states)" if "n_states" in d else ""))
        if "transmissibility" not in d:
            for f in d["failures"]:
                print(f"  {f}")
            continue
        t = d["transmissibility"]
        print(f"  transmissibility: peak {t['peak_db']:+.2f} dB at {t['peak_hz']:.2f} Hz; "
              f"30 Hz {t['at_30hz_db']:+.2f} dB (passive {t['passive_at_30hz_db']:+.2f}); "
              f"100 Hz {t['at_100hz_db']:+.2f} dB (passive {t['passive_at_100hz_db']:+.2f})")
        print(f"  closed loop: spectral radius {d['spectral_radius']:.6f} "
              f"({'stable' if d['stable'] else 'UNSTABLE'}); dominant poles:")
        for pole in d["dominant_poles"]:
            print(f"    |z| = {pole['abs_z']:.6f}  {pole['natural_hz']:8.3f} Hz  zeta = {pole['damping']:.3f}")
        print("  margins, loop broken at one actuator with the others closed:")
        for i, m in enumerate(d["loop_at_a_time"]):
            # None in the report is an infinite margin: the loop never crosses there.
            gm = ("GM inf (no phase crossover)" if m["gain_margin_db"] is None else
                  f"GM {m['gain_margin_db']:.1f} dB at {m['phase_crossover_hz']:.1f} Hz")
            pm = ("PM inf (|L| < 1 everywhere)" if m["phase_margin_deg"] is None else
                  f"PM {m['phase_margin_deg']:.1f} deg at {m['gain_crossover_hz']:.1f} Hz")
            print(f"    loop {i + 1}: {gm}, {pm}")
        mm = d["mimo"]
        lo, hi = mm["simultaneous_gain_margin_db"]
        print(f"  MIMO: min sigma(I + L) = {mm['min_return_difference']:.3f} at {mm['at_hz']:.1f} Hz "
              f"-> all loops together tolerate gain {lo:+.1f}/{_fmt(hi, '+.1f')} dB or phase "
              f"+-{mm['simultaneous_phase_margin_deg']:.1f} deg")
        sn = d["sensor_noise"]
        print(f"  sensor noise {sn['accel_m_per_s2_rms']:.1e} m/s^2 rms -> force noise "
              + " ".join(_fmt(v, ".3g") for v in sn["force_N_rms"]) + " N rms")
        if "design" in d and "structure" in d["design"]:
            est = ("estimator model at the loop rate" if d["design"]["structure"]["n_states"] == 6 else
                   "estimator model (table + floor; no force moves the floor)")
            for label, key in (("continuous table, eqs. 40-41", "structure_continuous"), (est, "structure")):
                s = d["design"][key]
                print(f"  {label}: rank S = {s['controllability_rank']}/{s['n_states']} "
                      f"(min sv {s['controllability_min_sv']:.2e}), rank P = {s['observability_rank']}/"
                      f"{s['n_states']} (min sv {s['observability_min_sv']:.2e}), rank B = {s['rank_B']}, "
                      f"rank C = {s['rank_C']}")
        if "objectives" in d:
            print_objectives(d["objectives"], "  ")
        for n in d.get("notes", []):
            print(f"  note: {n}")
        for f in d["failures"]:
            print(f"  FAILED: {f}")


def _fmt(x: float | None, spec: str = ".1f") -> str:
    """A report number; None there is an infinite value (to_jsonable's rendering of inf)."""
    if x is None or np.isinf(x):
        return "inf"
    return "n/a" if np.isnan(x) else format(x, spec)


def print_objectives(o: dict, indent: str = "") -> None:
    """The objectives block of the report (Objectives.summary with targets), one target a line."""
    t, met = o["targets"], o["met"]

    def mark(key: str) -> str:
        return "met" if met[key] else "NOT MET"

    print(f"{indent}objectives (issue 16 targets, sampled loop):")
    below = o.get("peak_below_band_db")
    below_text = "" if below is None else f"; below {t['band_hz'][0]:g} Hz at most {below:+.3f} dB"
    print(f"{indent}  peak {o['peak_db']:+.3f} dB at {o['peak_hz']:.2f} Hz (target <= {t['peak_db']:+g} over "
          f"{t['band_hz'][0]:g}-{t['band_hz'][1]:g} Hz): {mark('peak')}{below_text}")
    print(f"{indent}  at the passive resonance {o['resonance_hz']:.2f} Hz: {o['resonance_reduction_db']:.1f} dB below "
          f"passive (target >= {t['resonance_reduction_db']:g}): {mark('resonance')}")
    print(f"{indent}  30 Hz {o['excess_30hz_db']:+.2f} dB vs passive (target <= {t['excess_30hz_db']:+g}): "
          f"{mark('30 Hz')}; 100 Hz {o['excess_100hz_db']:+.2f} dB (target <= {t['excess_100hz_db']:+g}): "
          f"{mark('100 Hz')}")
    print(f"{indent}  disk margin per loop +-{_fmt(o['disk_gain_margin_loop_db'])} dB / "
          f"+-{_fmt(o['disk_phase_margin_loop_deg'])} deg, all loops at once "
          f"+-{_fmt(o['disk_gain_margin_all_db'])} dB / +-{_fmt(o['disk_phase_margin_all_deg'])} deg "
          f"[{o.get('disk_margin_all_method', 'bound')}] (target +-{t['disk_gain_margin_db']:g} dB / +-{t['disk_phase_margin_deg']:g} deg): "
          f"{mark('disk margin per loop')} / {mark('disk margin all loops')}")
    radii = o["robust_spectral_radius"]
    if radii:
        worst = max(radii, key=lambda k: radii[k])
        bad = [k for k, r in radii.items() if r >= 1.0]
        print(f"{indent}  uncertainty set ({len(radii)} plants): "
              + (f"UNSTABLE on {', '.join(bad)}" if bad else "stable on all")
              + f"; largest spectral radius {radii[worst]:.6f} ({worst}): {mark('robust stability')}")
    print(f"{indent}  force: sensor noise {_fmt(o['noise_force_N_rms'], '.3g')} N rms (budget "
          f"{t['noise_force_fraction'] * o['force_limit_N']:.3g} N): {mark('noise force')}; design floor "
          f"{t['floor_level_m_per_s2_rms']:g} m/s^2 rms needs {_fmt(o['floor_force_N_rms'], '.3g')} N rms "
          f"(3 sigma <= limit {o['force_limit_N']:g} N): {mark('floor force')}")
    lo, hi = t["lowfreq_band_hz"]
    print(f"{indent}  low-frequency force on sensor noise (white + 1/f + random walk): "
          f"{_fmt(o['noise_force_lowfreq_N_rms'], '.3g')} N rms over {lo:g}-{hi:g} Hz (budget "
          f"{t['lowfreq_noise_force_fraction'] * o['force_limit_N']:.3g} N): {mark('low-frequency noise force')}; "
          f"{_fmt(o['noise_force_total_N_rms'], '.3g')} N rms from {lo:g} Hz to Nyquist")


def _run_tune(args: argparse.Namespace, cfg, rate: float) -> int:
    """``avis design --tune``: search, print, plot, optionally write (module docstring)."""
    from avis.config import load_payload
    from avis.controllers import DesignError
    from avis.controllers.loop_shaping import design_loop_shaping
    from avis.controllers.objectives import LoopEvaluator, Targets
    from avis.controllers.sampled import analyze_loop
    from avis.controllers.spec import specs_from_config
    from avis.controllers.tuning import tune_loop_shaping
    from avis.tools.plots.controllers import plot_design_transmissibility

    try:
        specs = specs_from_config(cfg, rate)
    except DesignError as exc:
        return fail(f"cannot design controllers: {exc}")
    force_limit = float(cfg.section("actuators")["force_limit_N"])
    targets = Targets()
    from avis.controllers.noise_force import sensor_noise_from_config
    noise = sensor_noise_from_config(cfg.section("sensors"))
    from avis.cli.batch_options import open_map, wants_cluster

    # On a cluster each generation is evaluated at once (updating='deferred'): its own, equally
    # seeded path, the same on any cluster and serially (docs/batch.md).
    with open_map(args, "tuning") if wants_cluster(args) else contextlib.nullcontext() as m:
        where = m.where.describe() if m is not None else "this process"
        res = tune_loop_shaping(cfg.table, rate, force_limit, specs.sensor_noise_m_per_s2_rms, specs.loop_shaping,
                                targets, seed=args.seed, maxiter=args.generations, sensor_noise=noise, map_=m)
    tuned = design_loop_shaping(cfg.table, res.parameters.spec(specs.loop_shaping), rate)
    current = design_loop_shaping(cfg.table, specs.loop_shaping, rate)
    ev = LoopEvaluator(cfg.table, rate, force_limit, specs.sensor_noise_m_per_s2_rms, targets=targets,
                       sensor_noise=noise)
    before = ev.evaluate(current.A, current.B, current.C, current.D)
    summary = to_jsonable(res.summary(targets))
    summary["before"] = to_jsonable(before.summary(targets))
    summary["config"] = cfg.path
    summary["ran_on"] = where
    usable = res.objectives.robust_stable and all(
        res.met[k] for k in ("disk margin per loop", "disk margin all loops", "noise force", "floor force",
                             "low-frequency noise force"))
    f = np.logspace(-1, np.log10(0.499 * rate), 800)
    def label(head: str, s: Any) -> str:
        lead = f", lead {s.lead_zero_hz:.3g}/{s.lead_pole_hz:.3g} Hz" if s.lead_zero_hz is not None else ", no lead"
        return f"{head}: {s.bandwidth_hz:.3g} Hz crossover, {s.leak_hz:.3g} Hz leak{lead}, {s.rolloff_hz:.3g} Hz roll-off"

    from avis.plant import transmissibility
    curves: dict[str, np.ndarray] = {"passive": transmissibility(cfg.table, f)}
    for name, d in ((label("before (payload file)", specs.loop_shaping), current),
                    (label("tuned", res.parameters.spec(specs.loop_shaping)), tuned)):
        curves[name] = analyze_loop(cfg.table, rate, d.A, d.B, d.C, d.D, freqs_hz=f).transmissibility
    png = output_dir(args.out) / f"tuned_{cfg.name}_{int(round(rate))}hz_transmissibility.png"
    plot_design_transmissibility(f, curves, png, title=f"Loop shaping tuned for '{cfg.name}', {rate:g} Hz loop "
                                                       f"(ZOH + 1 sample delay)")
    summary["plot"] = str(png)
    if args.write and usable:
        try:
            _write_tuned(cfg.path, res.parameters, rate)
            load_payload(cfg.path)
        except Exception as exc:  # the file is restored by _write_tuned on a failed re-read
            return fail(f"could not write the tuned values into {cfg.path}: {exc}")
        summary["written"] = cfg.path
    if json_to_stdout(args):
        print_json(summary)
    else:
        if args.json:
            print(f"wrote {write_json(summary, args.json)}")
        q = res.parameters
        print(f"payload {cfg.name} ({cfg.path}), loop rate {rate:g} Hz: {res.evaluations} designs evaluated in "
              f"{res.seconds:.1f} s (differential evolution, seed {args.seed}, {len(res.runs)} weights, {where})")
        print(f"tuned: crossover {q.crossover_hz:.2f} Hz, leak {q.leak_hz:.4f} Hz, lead {q.lead_zero_hz:.1f}/"
              f"{q.lead_pole_hz:.1f} Hz, roll-off {q.rolloff_hz:.1f} Hz (zeta {q.rolloff_damping:.2f})")
        print_objectives(summary["objectives"], "")
        print("the payload file's design, for comparison:")
        print_objectives(summary["before"], "  ")
        print(f"Pareto front of the {len(res.pareto)} designs that hold every margin, stability and budget "
              f"constraint (peak, 30 Hz and 100 Hz excess over passive, all minimised):")
        print("   peak dB   30 Hz dB  100 Hz dB  resonance dB  disk all dB  crossover  leak    lead         roll-off")
        step = max(1, len(res.pareto) // 15)
        for qq, o in res.pareto[::step]:
            print(f"  {o.peak_db:+8.3f}  {o.excess_30hz_db:+8.2f}  {o.excess_100hz_db:+8.2f}  "
                  f"{o.resonance_reduction_db:11.1f}  {o.disk_gain_margin_all_db:11.1f}  {qq.crossover_hz:7.1f} Hz "
                  f"{qq.leak_hz:.3f}  {qq.lead_zero_hz:5.0f}/{qq.lead_pole_hz:4.0f}  {qq.rolloff_hz:5.0f} Hz")
        print("controllers.loop_shaping values:\n  " + q.yaml().replace("\n", "\n  "))
        print(f"wrote {png}")
        if "written" in summary:
            print(f"wrote the tuned values into {cfg.path}")
    if not usable:
        print("avis: error: the tuner found no design that holds the margins, robust stability and force "
              "budgets; nothing written", file=sys.stderr)
        return 2
    if not res.all_met:
        missed = [k for k, v in res.met.items() if not v]
        print(f"avis: warning: the tuned design misses: {', '.join(missed)}", file=sys.stderr)
        return 1
    return 0


#: The keys --write sets in controllers.loop_shaping: LoopShapingParameters.yaml() and the rate.
_TUNED_KEYS = ("bandwidth_hz", "leak_hz", "lead_zero_hz", "lead_pole_hz", "rolloff_hz", "rolloff_damping",
               "tuned_for_rate_hz")


def _write_tuned(path: str, q, rate_hz: float) -> None:
    """Set the tuned keys in the file's ``controllers.loop_shaping`` block, keeping every other line.

    Lines of those keys (also commented-out ones) are replaced in place or added at the end of the
    block; the section is created when the file has none. The file is re-read by the caller; on a
    failure here or there the original text is put back.
    """
    from pathlib import Path

    p = Path(path)
    original = p.read_text()
    values = dict(line.split(": ", 1) for line in q.yaml().splitlines())
    values["tuned_for_rate_hz"] = f"{rate_hz:g}"
    note = "    # tuned by `avis design --tune` (controllers/tuning.py; docs/controllers.md)"
    lines = original.splitlines()
    top = next((i for i, ln in enumerate(lines) if ln.rstrip() == "controllers:"), None)
    tuned = [note] + [f"    {k}: {values[k]}" for k in _TUNED_KEYS]
    if top is None:
        lines += ["", "controllers:", "  loop_shaping:"] + tuned
    else:
        end = next((i for i in range(top + 1, len(lines)) if lines[i] and not lines[i].startswith(" ")
                    and not lines[i].startswith("#")), len(lines))
        ls = next((i for i in range(top + 1, end) if lines[i].strip().startswith("loop_shaping:")), None)
        if ls is None:
            lines[top + 1:top + 1] = ["  loop_shaping:"] + tuned
        else:
            stop = next((i for i in range(ls + 1, end) if lines[i].strip() and not lines[i].startswith("    ")
                         and not lines[i].lstrip().startswith("#")), end)
            block = [ln for ln in lines[ls + 1:stop]
                     if ln.strip().lstrip("#").strip().split(":", 1)[0] not in _TUNED_KEYS and ln != note]
            while block and not block[-1].strip():
                block.pop()
            lines[ls + 1:stop] = tuned + block
    try:
        p.write_text("\n".join(lines) + "\n")
        from avis.config import load_payload
        load_payload(p)
    except Exception:
        p.write_text(original)
        raise
