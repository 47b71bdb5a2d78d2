"""``avis design``: design and check every controller for a payload at the loop rate.

Prints margins, closed-loop poles and transmissibility figures of the loop shaping, observer
(pole placement) and LQG designs on the sampled loop (ZOH + one sample of delay), writes the
seed's Fig. 13 (passive and controlled transmissibility on one plot) and says where. Exit
status 0 when every design passes its checks, 2 otherwise (each failure is named).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from avis.cli.common import CommandError, add_config_argument, add_output_argument, fail, load_config, output_dir, print_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    parser.add_argument("--rate", metavar="HZ", type=float, default=None,
                        help="loop rate [Hz] (default: the payload's runtime.rate_hz)")
    parser.add_argument("--json", action="store_true", help="print the design report as JSON")
    add_output_argument(parser)


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args)
    except CommandError as exc:
        return fail(str(exc))
    from avis.controllers import DesignError, design_controllers
    from avis.tools.plots.controllers import plot_design_transmissibility, plot_loop_gains

    rate = args.rate if args.rate is not None else float(cfg.section("runtime")["rate_hz"])
    try:
        designs = design_controllers(cfg, rate_hz=rate)
    except DesignError as exc:
        return fail(f"cannot design controllers: {exc}")
    curves = {"passive": designs.passive}
    labels = {"loop_shaping": "loop shaping (SISO)", "pole_placement": "observer + pole placement (MIMO)",
              "lqg": "LQG with floor model (MIMO)"}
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
    report["config"] = cfg.path
    report["plot"] = str(png)
    report["plot_loop_gain"] = str(png_loops)
    if args.json:
        print_json(report)
        return 0 if designs.ok else 2
    _print_text(report)
    print(f"wrote {png}")
    print(f"wrote {png_loops}")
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
        for n in d.get("notes", []):
            print(f"  note: {n}")
        for f in d["failures"]:
            print(f"  FAILED: {f}")


def _fmt(x: float | None, spec: str = ".1f") -> str:
    """A report number; None there is an infinite value (to_jsonable's rendering of inf)."""
    if x is None or np.isinf(x):
        return "inf"
    return "n/a" if np.isnan(x) else format(x, spec)
