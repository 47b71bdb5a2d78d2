"""``avis model``: modal frequencies and damping, static deflection and passive transmissibility."""
from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from avis.plant import db, modes, transmissibility

from avis.cli.common import (
    add_config_argument, add_json_argument, add_output_argument, json_to_stdout, load_config, output_dir, print_json,
    write_json,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    add_output_argument(parser)
    add_json_argument(parser, "the model report", bare=True)


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args)
    from avis.tools.plots.curves import plot_transmissibility

    p = cfg.table
    freqs = np.logspace(np.log10(0.5), np.log10(500.0), 800)
    T = transmissibility(p, freqs)
    peak = int(np.argmax(np.abs(T)))
    png = output_dir(args.out) / f"model_{cfg.name}_transmissibility.png"
    plot_transmissibility(freqs, {"passive": T}, png, title=f"Passive transmissibility, payload '{cfg.name}'")
    ms = modes(p)
    report: dict[str, Any] = {
        "payload": cfg.name,
        "config": cfg.path,
        "modes": [{"name": m.name, "undamped_hz": m.undamped_hz, "damped_hz": m.damped_hz,
                   "damping_ratio": m.damping_ratio} for m in ms],
        "springs": {
            "static_load_N": cfg.static.load_N,
            "static_deflection_mm": cfg.static.deflection_m * 1e3,
            "stiffness_N_per_m": cfg.static.stiffness_N_per_m,
        },
        "transmissibility": {"peak_db": float(db(T[peak])), "peak_hz": float(freqs[peak]),
                             "at_30hz_db": float(db(transmissibility(p, np.array([30.0])))[0]),
                             "at_100hz_db": float(db(transmissibility(p, np.array([100.0])))[0])},
        "plot": str(png),
    }
    if json_to_stdout(args):
        print_json(report)
        return 0
    print(f"payload {cfg.name} ({cfg.path}): m = {p.mass_kg:.3f} kg, "
          f"Jxx = {p.inertia_xx_kgm2:.3f}, Jyy = {p.inertia_yy_kgm2:.3f} kg m^2, "
          f"centre of mass ({p.com_x_m * 1e3:.1f}, {p.com_y_m * 1e3:.1f}) mm")
    print("modes:")
    for m in ms:
        print(f"  {m.name:8s} {m.undamped_hz:7.3f} Hz undamped  {m.damped_hz:7.3f} Hz damped  zeta = {m.damping_ratio:.4f}")
    print("springs:        1        2        3        4")
    print("  load [N]   " + " ".join(f"{v:8.2f}" for v in cfg.static.load_N))
    print("  defl [mm]  " + " ".join(f"{v:8.3f}" for v in cfg.static.deflection_m * 1e3))
    print("  k [N/m]    " + " ".join(f"{v:8.1f}" for v in cfg.static.stiffness_N_per_m))
    t = report["transmissibility"]
    print(f"passive transmissibility: peak {t['peak_db']:+.1f} dB at {t['peak_hz']:.2f} Hz, "
          f"{t['at_30hz_db']:+.1f} dB at 30 Hz, {t['at_100hz_db']:+.1f} dB at 100 Hz")
    print(f"wrote {png}")
    if args.json:
        print(f"wrote {write_json(report, args.json)}")
    return 0
