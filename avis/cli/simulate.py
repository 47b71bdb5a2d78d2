"""``avis simulate``: an open-loop recording of the simulated plant, any physics switched on.

    avis simulate --config FILE --out REC.csv [--duration S] [--rate HZ]
                  [--excitation random|multisine|sweep|none] [--levels 1,2,4] [--force-rms N]
                  [--floor random|sine|sweep|none] [--floor-rms A] [--effect NAME:key=value,...]...
                  [--true k=...,ka=...,Da=...] [--seed N]
    avis simulate --config RIG.yaml --model FINAL.json --input REC.csv --out SIM.csv

The payload's ``simulation:`` section gives the defaults; the options here override it
(``--effect`` adds to the file's effects, ``--true`` replaces its truth overrides key by key).
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

from avis.cli.common import add_config_argument, add_json_argument, fail, load_config, report_result


def _levels(text: str) -> tuple[float, ...]:
    try:
        levels = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"--levels: expected numbers separated by commas, got {text!r}") from None
    if not levels or any(not v > 0 for v in levels):
        raise argparse.ArgumentTypeError(f"--levels: expected positive numbers, got {text!r}")
    return levels


def _effect_names() -> list[str]:
    """The effects the simulator knows, from the registry at call time (avis.plant.effects)."""
    from avis.plant.effects import EFFECTS, contract_names

    return list(dict.fromkeys([*EFFECTS, *contract_names().values()]))


def _effect_arg(text: str) -> str:
    name = text.partition(":")[0].strip()
    if name not in _effect_names():
        raise argparse.ArgumentTypeError(f"unknown effect {name!r} (choose from {', '.join(_effect_names())})")
    return text


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    parser.add_argument("--out", metavar="REC.csv", required=True, help="recording to write (REC.yaml beside it)")
    parser.add_argument("--duration", metavar="S", type=float, default=60.0, help="length [s] (default 60)")
    parser.add_argument("--rate", metavar="HZ", type=float, default=None,
                        help="sample rate [Hz] (default: the payload's runtime.rate_hz)")
    parser.add_argument("--excitation", choices=("random", "multisine", "sweep", "none"), default="random",
                        help="actuator force (default random: independent white noise on all four)")
    parser.add_argument("--levels", type=_levels, default=(1.0,), metavar="L1,L2,...",
                        help="stepped force levels, equal segments (e.g. 1,2,4)")
    parser.add_argument("--force-rms", metavar="N", type=float, default=1.0, help="force per actuator at level 1 [N rms]")
    parser.add_argument("--floor", choices=("random", "sine", "sweep", "none"), default=None,
                        help="floor excitation (default: the payload's simulation.floor.kind)")
    parser.add_argument("--floor-rms", metavar="A", type=float, default=None, help="floor acceleration [m/s^2 rms]")
    parser.add_argument("--effect", action="append", default=[], metavar="NAME:key=value,...", type=_effect_arg,
                        help="switch on an effect, e.g. time_delay:delay_s=0.0013 (repeatable); NAME one of "
                             + ", ".join(_effect_names()))
    parser.add_argument("--true", metavar="k=...,ka=...", default=None,
                        help="true parameters differing from the payload (k, ka, Da, m, Jxx, Jyy)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--model", metavar="FINAL.json", default=None,
                        help="a rig model (avis-rig-model/1, or a rig diagnosis JSON's final_model): simulate it from "
                             "--input's input column instead of the plant (--config then names the rig file)")
    parser.add_argument("--input", metavar="REC.csv", default=None, help="with --model: the recording to drive it with")
    add_json_argument(parser, "what was written (files, length, rate, excitation, effects)")


def run(args: argparse.Namespace) -> int:
    if args.model is not None:  # a rig model (avis diagnose's final_model) from a recording's input
        from avis.cli.rig import run_simulate

        return run_simulate(args)
    cfg = load_config(args)
    from avis.drivers.sim import SimSettings, parse_effect, parse_truth
    from avis.drivers.sim.recording import Excitation, simulate_recording

    try:
        settings = SimSettings.from_config(cfg)
        floor = settings.floor
        if args.floor is not None:
            floor = replace(floor, kind=args.floor)
        if args.floor_rms is not None:
            floor = replace(floor, level_m_per_s2_rms=args.floor_rms)
        effects = tuple(parse_effect(e) for e in args.effect)
        truth = settings.truth
        if args.true:
            truth = replace(truth, **parse_truth(args.true).as_dict())
        settings = replace(settings, floor=floor, effects=settings.effects + effects, truth=truth)
        if not args.duration > 0:
            raise ValueError(f"--duration must be > 0, got {args.duration}")
        exc = Excitation(kind=args.excitation, force_rms_N=args.force_rms, levels=args.levels)
        t0 = time.perf_counter()
        path = simulate_recording(cfg, settings, args.duration, args.rate, exc, args.seed, args.out)
    except ValueError as exc:
        return fail(str(exc))
    except OSError as exc:
        return fail(f"cannot write {args.out}: {exc.strerror or exc}")
    names = ", ".join(e.name for e in settings.effects) or "none"
    elapsed = time.perf_counter() - t0
    doc = {"recording": str(path), "sidecar": str(path.with_suffix(".yaml")), "duration_s": args.duration,
           "rate_hz": args.rate if args.rate else float(cfg.section("runtime")["rate_hz"]), "excitation": args.excitation, "force_rms_N": args.force_rms,
           "levels": list(args.levels), "floor": floor.kind, "effects": [e.name for e in settings.effects],
           "seed": args.seed, "elapsed_s": elapsed}
    report_result(args, doc, f"wrote {path} and {path.with_suffix('.yaml')}: {args.duration:g} s, {args.excitation} "
                             f"force {args.force_rms:g} N rms x levels {','.join(f'{v:g}' for v in args.levels)}, "
                             f"floor {floor.kind}, effects {names} ({elapsed:.1f} s)")
    return 0
