"""Benchmark case ``diagnose_effects``: ``diagnose`` per concealed effect, 60 s at 2 kHz.

The concealed-effect recordings of :mod:`avis.tools.diagnosis.concealed` (white force at three
levels, drifted parameters, floor motion, one effect each, the simulator's chain stated), and
the sigma-delta chain (offset +2 samples with a 4th-order 700 Hz low-pass, unstated) on clean
data. Each row is the median over ``repeats`` of the in-process diagnosis time
(``Diagnosis.elapsed_s``: reading, FRFs, all three layers; no interpreter start), against the
issue-17 target of 10 s, and the median CPU time of the process over the same call (the
diagnosis runs single-threaded, so on a machine shared with other work the CPU time is what
the wall time would be on an idle core). The recordings are generated once per case, outside
the timing.
"""
from __future__ import annotations

import tempfile
import time

import numpy as np

from avis.bench.rows import Row

#: Case of the quick run (the slowest seen).
QUICK = ("sensor_gain",)
TARGET_S = 10.0


def diagnosis_effect_rows(quick: bool) -> list[Row]:
    """Median diagnosis time per concealed effect (3 repeats; one repeat of sensor_gain in quick mode)."""
    from avis.config import load_payload
    from avis.tools.diagnosis.concealed import CASES, CHAINS, generate
    from avis.tools.diagnosis.diagnose import diagnose

    cfg = load_payload()
    repeats = 1 if quick else 3
    cases = [(c, "default") for c in (QUICK if quick else CASES)] + ([] if quick else [("clean", "offset+2+aa700")])
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for case, chain in cases:
            g = generate(case, d, 0, cfg, chain=CHAINS[chain], state_chain=chain == "default")
            times, cpu = [], []
            named = "-"
            for _ in range(repeats):
                c0 = time.process_time()
                out = diagnose(g.path, cfg.table)
                cpu.append(time.process_time() - c0)
                times.append(out.elapsed_s)
                phys = [f["effect"] for f in out.json["findings"]]
                named = ", ".join(phys) if phys else "none"
            med = float(np.median(times))
            rows.append(Row(f"diagnose {case}" + ("" if chain == "default" else f" ({chain} chain)"),
                            f"median of {repeats}", value=med, unit="s",
                            note=f"target <= {TARGET_S:g} s; CPU {float(np.median(cpu)):.1f} s; wall range "
                                 f"{min(times):.1f}-{max(times):.1f} s; named: {named}"))
            g.path.unlink()
            g.path.with_suffix(".yaml").unlink()
    return rows
