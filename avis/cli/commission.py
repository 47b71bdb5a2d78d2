"""``avis commission``: excite, record, identify, update, redesign, swap in, verify, report.

    avis commission [--socket PATH] [--work DIR] [--step STEP[,STEP...]] [--mode loop_shaping]
                    [--excitation multisine|random|sweep] [--level N] [--band LO,HI]
                    [--period S] [--periods-per-block N] [--duration S] [--measure S]
                    [--write-config NEW.yaml] [--quiet]

Against a running daemon (``avis run``, any driver): the steps of avis.workflows.commissioning
in order, or only those named by ``--step`` (each reads the earlier ones' results from the work
folder). Progress is shown on the terminal; the report is ``WORK/report/index.html``.

Exit status: 0 when every step that ran passed its checks (for a full run: the table is
commissioned), 1 when a check failed (the report says which and what to do next), 2 for
unusable input or a daemon that refused, 130 on Ctrl-C (the table is left passive).
"""
from __future__ import annotations

import argparse
import sys

from avis.cli.common import add_json_argument, print_json, progress_wanted, write_json
from avis.workflows.commissioning import STEPS, CommissionError, Options, Session, SocketTable
from avis.runtime.bundle import ACTIVE_MODES
from avis.runtime.excitation import KINDS


def _pair(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI in Hz, got {text!r}") from None
    if not 0 < lo < hi:
        raise argparse.ArgumentTypeError(f"expected 0 < LO < HI, got {text!r}")
    return lo, hi


def _steps(text: str) -> tuple[str, ...]:
    out = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in out if s not in STEPS]
    if bad or not out:
        raise argparse.ArgumentTypeError(f"unknown step(s) {', '.join(bad) or text!r}; steps: {', '.join(STEPS)}")
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--socket", metavar="PATH", default=None, help="the daemon's control socket (default: as avis ctl)")
    parser.add_argument("--work", metavar="DIR", default="avis-commission",
                        help="folder for recordings, state, updated payload and report (default ./avis-commission)")
    parser.add_argument("--step", type=_steps, default=STEPS, metavar="STEP[,STEP]",
                        help=f"run only these steps ({', '.join(STEPS)}); default all in order")
    parser.add_argument("--mode", choices=[m for m in ACTIVE_MODES], default="loop_shaping",
                        help="controller to design, check and swap in (default loop_shaping)")
    parser.add_argument("--excitation", choices=KINDS, default="multisine",
                        help="excitation kind (default multisine: Hadamard blocks, no leakage)")
    parser.add_argument("--level", type=float, default=1.5, help="excitation rms per actuator [N] (default 1.5)")
    parser.add_argument("--band", type=_pair, default=(1.0, 100.0), metavar="LO,HI",
                        help="excited and fitted band [Hz] (default 1,100)")
    parser.add_argument("--period", type=float, default=4.0, help="multisine / sweep period [s] (default 4: 0.25 Hz lines)")
    parser.add_argument("--periods-per-block", type=int, default=4,
                        help="periods per Hadamard block, the first transient (default 4: 64 s in all)")
    parser.add_argument("--duration", type=float, default=64.0, help="random excitation length [s] (default 64)")
    parser.add_argument("--seed", type=int, default=1, help="excitation seed")
    parser.add_argument("--measure", type=float, default=60.0, help="active measurement length [s] (default 60)")
    parser.add_argument("--write-config", metavar="NEW.yaml", default=None,
                        help="where the updated payload goes (default WORK/updated.yaml); written only if the fit passed")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    add_json_argument(parser, "the commissioning state at the end (every step's result)")


def run(args: argparse.Namespace) -> int:
    from avis.client import default_socket_path

    opt = Options(mode=args.mode, kind=args.excitation, level_N=args.level, band_hz=args.band, period_s=args.period,
                  periods_per_block=args.periods_per_block, random_s=args.duration, seed=args.seed,
                  measure_s=args.measure, write_config=args.write_config)
    needs_daemon = any(s in ("excite", "swap", "verify") for s in args.step)
    bar = None
    if progress_wanted(args.quiet or args.json == "-"):  # a captured log gets lines, not redraws
        from tqdm import tqdm

        bar = tqdm
    table = SocketTable(args.socket or default_socket_path()) if needs_daemon else None
    try:
        say = _tqdm_print if bar is not None else (_to_stderr if args.json == "-" else print)
        session = Session(table, args.work, opt, say=say, bar=bar)
        if bar is not None:
            with bar(total=len(args.step), desc="commission", unit="step") as overall:
                state = session.run(args.step, on_step=lambda step: (overall.set_postfix_str(step), overall.update(1)))
        else:
            state = session.run(args.step)
    except CommissionError as exc:
        print(f"avis commission: {exc}", file=sys.stderr)
        return 2
    finally:
        if table is not None:
            table.close()
    if args.json == "-":
        print_json(state)
    elif args.json:
        print(f"wrote {write_json(state, args.json)}")
    return 0 if _all_passed(state, args.step) else 1


def _to_stderr(msg: str) -> None:
    print(msg, file=sys.stderr)


def _tqdm_print(msg: str) -> None:
    from tqdm import tqdm

    tqdm.write(msg)


def _step_passed(state: dict, step: str) -> bool:
    entry = state.get(step)
    if entry is None:
        return False
    return bool(entry.get("passed", True))


def _all_passed(state: dict, steps: tuple[str, ...]) -> bool:
    return all(_step_passed(state, s) for s in steps)
