"""``avis design --certify N``: Monte-Carlo certification of the payload's designs, on a batch map.

Every design of the payload on the uncertainty set's members, every pair of them and N random
plants (:mod:`avis.controllers.certification`), one task per plant on dask.distributed (a
LocalCluster by default; ``--scheduler``). Prints per design the fraction stable, the worst peak
and the worst spectral radius with the plant that gave each, and every failing plant; exit
status 0 when every design passes on every plant, 1 when any fails, 2 for unusable input.
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from avis.cli.common import fail, json_to_stdout, print_json, write_json


def run_certify(args: argparse.Namespace, cfg: Any, rate: float) -> int:
    """Design, certify on the batch map, print the summary (module docstring)."""
    from avis.cli.batch_options import open_map
    from avis.controllers import DesignError, design_controllers
    from avis.controllers.certification import certify
    from avis.jsonable import to_jsonable

    if args.certify < 0:
        return fail(f"--certify {args.certify}: the number of random plants cannot be negative")
    try:
        designs = design_controllers(cfg, rate_hz=rate)
    except DesignError as exc:
        return fail(f"cannot design controllers: {exc}")
    t0 = time.perf_counter()
    with open_map(args, "certify") as m:
        where = m.where.describe()
        cert = certify(designs, cfg.table, float(cfg.section("actuators")["force_limit_N"]), args.certify,
                       seed=args.seed, max_peak_db=args.max_peak_db, map_=m)
    seconds = time.perf_counter() - t0
    doc = to_jsonable(cert.summary())
    doc.update(config=cfg.path, payload=cfg.name, rate_hz=rate, ran_on=where, seconds=seconds)
    if json_to_stdout(args):
        print_json(doc)
    else:
        limit = "stable" if cert.max_peak_db is None else f"stable and peak <= {cert.max_peak_db:+g} dB"
        print(f"payload {cfg.name} ({cfg.path}), {rate:g} Hz: {len(cert.cases)} plants (uncertainty-set members, "
              f"their pairs, {args.certify} random, seed {cert.seed}) on {where}, {seconds:.1f} s; a plant "
              f"passes when the loop is {limit}")
        print(f"  {'design':16s} {'stable':>8s}  {'worst peak dB':>13s}  {'on':28s} {'worst radius':>12s}  on")
        for d in cert.designs:
            print(f"  {d.design:16s} {100 * d.stable_fraction:7.1f}%  {d.worst_peak_db:+13.3f}  "
                  f"{d.worst_peak_case:28s} {d.worst_radius:12.6f}  {d.worst_radius_case}")
        if args.json:
            print(f"wrote {write_json(doc, args.json)}")
    for d in cert.designs:
        if d.failed:
            print(f"avis: error: design '{d.design}' fails on {len(d.failed)} of {d.cases} plants: "
                  + "; ".join(d.failed), file=sys.stderr)
    return 0 if cert.ok else 1
