"""Concealed-effect demonstration recordings, and the sweep that scores the diagnosis on them.

Each recording comes from the simulated plant (avis.drivers.sim: a time-domain simulation with
its own exact ZOH / sub-stepped discretisation, never the frequency-domain models the
diagnosis fits) with one effect of the diagnosis contract switched on at a level comparable to
the noise and the parameter drift:

* 60 s at 2 kHz, uncorrelated white random force on all four actuators at three rising levels
  (0.5, 1, 2 N rms, 20 s each);
* k, ka, Da drifted by a few per cent (uniform +-4 %, seeded), which parameter updating must
  absorb;
* random floor motion under the springs and the payload's sensor noise and ADC quantisation.

``python -m avis.tools.diagnosis.concealed --sweep 20 --out DIR`` diagnoses every effect (and clean
and wrong-mass recordings) for 20 seeds and writes the confusion matrix and false-positive rate
as markdown (docs/diagnosis.md carries the table).
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from avis.jsonable import to_jsonable

from avis.plant.effects import measurement_names, standard_cases
from avis.tools.diagnosis.effects import FIT_MODELS
from avis.recording import write_recording, standard_columns

#: Force levels [N rms per actuator] and their durations [s].
LEVELS_N = (0.5, 1.0, 2.0)
LEVEL_S = 20.0
RATE_HZ = 2000.0
DRIFT = 0.04

#: The concealed effects: sim settings parameters; channels where the effect has one. Each
#: effect's standard size is declared in its own module (``standard``, avis.plant.effects);
#: this is the built-in set, :func:`avis.plant.effects.standard_cases` the live one.
CONCEALED: dict[str, dict[str, Any]] = standard_cases()
#: Measurement chains of issue 17 (unstated in the sidecar unless the sweep says so).
CHAINS: dict[str, dict[str, Any]] = {
    "default": {},
    "offset-0.5": {"timing_offset_samples": -0.5},
    "offset+0.4": {"timing_offset_samples": 0.4},
    "offset+2": {"timing_offset_samples": 2.0},
    "offset+5": {"timing_offset_samples": 5.0},
    "point": {"adc": "point"},
    "point+2": {"adc": "point", "timing_offset_samples": 2.0},
    "aa700": {"antialias_hz": 700.0, "antialias_order": 4},
    # A sigma-delta DAQ: converter latency and an anti-aliasing filter together (the filter's
    # group delay, 1.19 samples, trades off against the offset at low frequency).
    "offset+2+aa700": {"timing_offset_samples": 2.0, "antialias_hz": 700.0, "antialias_order": 4},
}
#: Main parameter of each effect as the sim names it (for the scoring).
MAIN = {n: FIT_MODELS[n].main for n in CONCEALED}
CASES = ("clean", "mass") + tuple(CONCEALED)


@dataclass(frozen=True)
class Generated:
    """A generated recording and what is really in it."""

    path: Path
    case: str
    truth: dict[str, Any]


def forces(seed: int, levels_N: Sequence[float] = LEVELS_N, level_s: float = LEVEL_S,
           rate_hz: float = RATE_HZ, band_hz: tuple[float, float] | None = None) -> np.ndarray:
    """Gaussian force on each actuator, independent, at rising rms levels, shape (n, 4).

    White, or (``band_hz``) band-limited by a 4th-order Butterworth band-pass and rescaled to
    the level's rms: a shaker amplifier's or a DAQ generator's excitation, with no force (so
    little information) above the band.
    """
    import scipy.signal

    rng = np.random.default_rng([seed, 7])
    n_l = int(round(level_s * rate_hz))
    if band_hz is None:
        return np.vstack([lv * rng.standard_normal((n_l, 4)) for lv in levels_N])
    # 1 s of filter start-up discarded, so every level has the stationary spectrum.
    n0 = int(rate_hz)
    sos = scipy.signal.butter(4, band_hz, "bandpass", fs=rate_hz, output="sos")
    w = scipy.signal.sosfilt(sos, rng.standard_normal((n_l * len(levels_N) + n0, 4)), axis=0)[n0:]
    w /= np.std(w, axis=0)
    return np.vstack([lv * w[i * n_l:(i + 1) * n_l] for i, lv in enumerate(levels_N)])


def generate(case: str, out_dir: str | Path, seed: int = 0, cfg=None, effect_values: dict | None = None,
             floor: Any = None, chain: dict | None = None, state_chain: bool | Sequence[str] = True,
             band_hz: tuple[float, float] | None = None, noise_m_per_s2_rms: float | None = None) -> Generated:
    """Write one concealed-effect recording (``case`` an effect name, ``clean`` or ``mass``).

    ``mass``: the payload is 8 % heavier than the configuration says (inertias with it), a
    parameter error the diagnosis must report as such. ``floor``: a FloorSettings for the floor
    motion (default: the simulator's, the same random motion under all four springs).
    ``chain``: the measurement chain of the recording, ``{"adc": ..., "timing_offset_samples":
    ..., "antialias_hz": ..., "antialias_order": ...}`` (any subset; default the simulator's:
    integrating, 0, none). ``state_chain``: write it into the sidecar (as a DAQ's datasheet
    would give it), or only the keys named, or (False) leave the diagnosis to find it.
    ``band_hz``: band-limited instead of white force (:func:`forces`); ``noise_m_per_s2_rms``:
    accelerometer noise (default the payload's).
    """
    from avis.config import load_payload
    from avis.drivers.sim.plant import SimulatedPlant
    from avis.drivers.sim.settings import SimSettings, TrueParameters, effect_from_mapping

    cfg = cfg or load_payload()
    p = cfg.table
    rng = np.random.default_rng([seed, 11])
    drift = 1.0 + rng.uniform(-DRIFT, DRIFT, 3)
    truth = dict(spring_stiffness_N_per_m=p.mean_spring_stiffness_N_per_m * drift[0],
                 actuator_stiffness_N_per_m=p.actuator_stiffness_N_per_m * drift[1],
                 actuator_damping_Ns_per_m=p.actuator_damping_Ns_per_m * drift[2])
    effects: tuple[Any, ...] = ()
    if case == "mass":
        truth.update(mass_kg=p.mass_kg * 1.08, inertia_xx_kgm2=p.inertia_xx_kgm2 * 1.08,
                     inertia_yy_kgm2=p.inertia_yy_kgm2 * 1.08)
    elif case != "clean":
        cases = standard_cases()
        if case not in cases:
            raise ValueError(f"unknown case {case!r}; known: {', '.join(('clean', 'mass') + tuple(cases))}")
        effects = (effect_from_mapping(case, effect_values or cases[case]),)
    ch: dict[str, Any] = {"adc": "integrating", "timing_offset_samples": 0.0, "antialias_hz": None, "antialias_order": None}
    ch.update(chain or {})
    if ch["timing_offset_samples"]:
        effects += (effect_from_mapping("sampling_offset", {"offset_samples": ch["timing_offset_samples"]}),)
    if ch["antialias_hz"]:
        effects += (effect_from_mapping("sensor_lowpass", {"corner_hz": ch["antialias_hz"],
                                                           "order": ch["antialias_order"] or 4}),)
    extra: dict[str, Any] = {} if floor is None else {"floor": floor}
    if noise_m_per_s2_rms is not None:
        extra["noise_m_per_s2_rms"] = noise_m_per_s2_rms
    settings = SimSettings(effects=effects, truth=TrueParameters(**truth), substeps=2, adc=ch["adc"], **extra)
    plant = SimulatedPlant(cfg, RATE_HZ, settings, seed=seed)
    u = forces(seed, band_hz=band_hz)
    y, b = plant.run(u)
    t = np.arange(u.shape[0]) / RATE_HZ
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"concealed_{case}_seed{seed}.csv"
    tr = plant.truth()
    tr["case"] = case
    meta = {"mode": "open_loop", "excitation": [f"u{i}" for i in range(1, 5)], "payload": cfg.name,
            "notes": f"concealed-effect demonstration ({case}), seed {seed}", "truth": to_jsonable(tr)}
    if state_chain is True:
        meta.update(ch)
    elif state_chain:
        meta.update({k: ch[k] for k in state_chain})
    write_recording(path, standard_columns(("u", "y", "b")), np.column_stack([t, u, y, b]), RATE_HZ, meta)
    return Generated(path, case, tr)


def score(case: str, truth: dict, doc: dict) -> dict[str, Any]:
    """Did the diagnosis name the right thing? Main-parameter error for concealed effects."""
    physics = [f for f in doc["findings"] if f["effect"] not in measurement_names()]
    named = physics[0]["effect"] if physics else "none"
    ch = physics[0]["channel"] if physics else None
    res = {"case": case, "named": named, "channel": ch, "rel_error": None,
           "final_over_noise": doc["residual"]["final"] / doc["residual"]["noise_floor"]}
    alike = [a["effect"] for f in physics[:1] for a in f["indistinguishable_from"]]
    res["truth_indistinguishable"] = case in alike
    if case in CONCEALED and named == case:
        tv = CONCEALED[case][MAIN[case]]
        key = MAIN[case]
        got = physics[0]["parameters"][key]["value"]
        res["rel_error"] = abs(got - tv) / abs(tv)
    if case == "mass":
        errs = [e["parameter"] for e in doc.get("parameter_errors", [])]
        res["mass_reported"] = "mass_kg" in errs
    return res


def sweep(n_seeds: int, out_dir: str | Path, cases: Sequence[str] = CASES, progress: bool = True,
          first_seed: int = 0, rows_file: str = "sweep_rows.jsonl", chain: str = "default") -> dict[str, Any]:
    """Generate and diagnose every case for seeds first..first+n-1; confusion matrix and rates.

    ``chain``: a key of :data:`CHAINS`, put into every recording unstated (``default``: the
    simulator's own chain, stated in the sidecar); ``time_delay`` recordings always state it
    (a timing offset and a transport delay are the same transfer from u to y).
    """
    from avis.config import load_payload

    from avis.tools.diagnosis.diagnose import diagnose

    cfg = load_payload()
    out = Path(out_dir)
    rows = []
    it = [(s, c) for s in range(first_seed, first_seed + n_seeds) for c in cases]
    try:
        from tqdm import tqdm

        it = tqdm(it, desc="sweep", file=sys.stderr, disable=not progress)
    except ImportError:  # pragma: no cover
        pass
    out.mkdir(parents=True, exist_ok=True)
    log = out / rows_file
    with open(log, "w", encoding="utf-8") as fh:
        for seed, case in it:
            g = generate(case, out / "recordings", seed, cfg, chain=CHAINS[chain],
                         state_chain=chain == "default" or case == "time_delay")
            d = diagnose(g.path, cfg.table)
            r = score(case, g.truth, d.json)
            r["seed"] = seed
            r["elapsed_s"] = d.elapsed_s
            r["chain"] = chain
            m = d.json["measurement"]
            r["measurement"] = {"adc": m["adc"], "offset_samples": m["timing_offset_samples"]["value"],
                                "antialias_hz": m["antialias_hz"], "antialias_order": m["antialias_order"]}
            rows.append(r)
            # One line per diagnosis as it finishes: a long sweep can be summarised part-way.
            fh.write(json.dumps(r, default=float) + "\n")
            fh.flush()
            g.path.unlink(); g.path.with_suffix(".yaml").unlink()
    return summarise(rows, cases)


def summarise_file(path: str | Path, cases: Sequence[str] = CASES) -> dict[str, Any]:
    """Summary of the rows (possibly unfinished) sweeps wrote to ``sweep_rows*.jsonl`` in a folder."""
    path = Path(path)
    files = sorted(path.glob("sweep_rows*.jsonl")) if path.is_dir() else [path]
    seen, rows = set(), []
    for fn in files:
        for line in fn.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                if (r["seed"], r["case"]) not in seen:
                    seen.add((r["seed"], r["case"]))
                    rows.append(r)
    return summarise(rows, [c for c in cases if any(r["case"] == c for r in rows)])


def summarise(rows: list[dict], cases: Sequence[str]) -> dict[str, Any]:
    names = ["none"] + list(CONCEALED)
    conf = {c: {n: 0 for n in names + ["other"]} for c in cases}
    for r in rows:
        conf[r["case"]][r["named"] if r["named"] in names else "other"] += 1
    clean = [r for r in rows if r["case"] == "clean"]
    fp = sum(r["named"] != "none" for r in clean) / max(len(clean), 1)
    hits = [r for r in rows if r["case"] in CONCEALED]
    correct = sum(r["named"] == r["case"] for r in hits) / max(len(hits), 1)
    alike = sum(r["named"] != r["case"] and bool(r.get("truth_indistinguishable")) for r in hits)
    errs = {c: [r["rel_error"] for r in rows if r["case"] == c and r["rel_error"] is not None] for c in CONCEALED}
    return {"rows": rows, "confusion": conf, "false_positive_rate": fp, "correct_rate": correct,
            "wrong_but_truth_indistinguishable": alike,
            "seeds": sorted({r["seed"] for r in rows}),
            "median_rel_error": {c: (float(np.median(v)) if v else None) for c, v in errs.items()},
            "mass_reported": sum(bool(r.get("mass_reported")) for r in rows if r["case"] == "mass"),
            "mean_elapsed_s": float(np.mean([r["elapsed_s"] for r in rows])) if rows else None}


def markdown(summary: dict) -> str:
    """Confusion matrix (rows: truth, columns: top finding) and the rates, as a markdown table."""
    conf = summary["confusion"]
    cols = ["none"] + list(CONCEALED) + ["other"]
    short = {c: c.replace("_", " ") for c in cols}
    lines = ["| true \\ named | " + " | ".join(short[c] for c in cols) + " | main param. median error |",
             "|---" * (len(cols) + 2) + "|"]
    for case, row in conf.items():
        err = summary["median_rel_error"].get(case)
        e = f"{100 * err:.1f} %" if err is not None else "-"
        lines.append(f"| {case} | " + " | ".join(str(row[c]) for c in cols) + f" | {e} |")
    lines.append("")
    lines.append(f"Seeds: {len(summary['seeds'])}. Effect named correctly (top finding): "
                 f"{100 * summary['correct_rate']:.0f} %"
                 f" (of the others, {summary.get('wrong_but_truth_indistinguishable', 0)} list the true effect as "
                 f"indistinguishable). "
                 f"False-positive rate on clean (drift-only) recordings: {100 * summary['false_positive_rate']:.0f} %. "
                 f"Wrong payload mass reported as mass_kg parameter error: {summary['mass_reported']} of "
                 f"{sum(conf.get('mass', {}).values())}. Mean diagnosis time {summary['mean_elapsed_s']:.1f} s.")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m avis.tools.diagnosis.concealed", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="avis-out/concealed", help="folder for recordings and results")
    ap.add_argument("--case", action="append", choices=CASES, help="generate one case (repeatable)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sweep", type=int, metavar="N", help="diagnose every case for seeds 0..N-1")
    ap.add_argument("--first-seed", type=int, default=0, help="first seed of the sweep (to split it over processes)")
    ap.add_argument("--summarise", action="store_true", help="print the table of OUT/sweep_rows*.jsonl so far")
    ap.add_argument("--chain", choices=list(CHAINS), default="default",
                    help="measurement chain of the sweep's recordings (issue 17), unstated in the sidecar")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.summarise:
        s = summarise_file(out)
        print(markdown(s))
        print(f"({len(s['rows'])} diagnoses)")
        return 0
    if args.sweep:
        summary = sweep(args.sweep, out, tuple(args.case) if args.case else CASES, first_seed=args.first_seed,
                        rows_file=f"sweep_rows_{args.first_seed}.jsonl" if args.first_seed else "sweep_rows.jsonl",
                        chain=args.chain, progress=sys.stderr.isatty())  # a bar only on a terminal
        out.mkdir(parents=True, exist_ok=True)
        (out / "sweep.json").write_text(json.dumps(summary, indent=2, default=float))
        md = markdown(summary)
        (out / "sweep.md").write_text(md + "\n")
        print(md)
        return 0
    for case in args.case or CASES:
        g = generate(case, out, args.seed)
        print(g.path)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
