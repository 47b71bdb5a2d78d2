"""``avis bench [--quick] [--json OUT | --json -] [--case NAME ...]``: the benchmark table (tools/bench.py)."""
from __future__ import annotations

import argparse
import sys
import time

from avis.cli.common import add_json_argument, json_to_stdout, progress_wanted, write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from avis.bench.cases import CASES

    parser.add_argument("--quick", action="store_true", help="short runs: a smoke test (1.5-2 min on a quiet 2-core machine)")
    add_json_argument(parser, "the rows (beside the table; with '-' the table goes to stderr)")
    parser.add_argument("--case", action="append", choices=sorted(CASES), help="run only this case (repeatable)")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from avis.bench.cases import CASES, format_table, machine_description, rows_to_json, run_cases

    names = args.case or list(CASES)
    t0 = time.perf_counter()
    rows = []
    with tqdm(names, desc="bench", unit="case", file=sys.stderr, leave=False, disable=not progress_wanted()) as bar:
        for name in bar:
            bar.set_postfix_str(name)
            rows.extend(run_cases([name], quick=args.quick))
    elapsed = time.perf_counter() - t0
    machine = machine_description()
    out = sys.stderr if json_to_stdout(args) else sys.stdout  # stdout is the JSON's alone then
    print(f"machine: {machine}", file=out)
    print(f"mode: {'quick' if args.quick else 'full'}; {elapsed:.1f} s", file=out)
    print(format_table(rows), file=out)
    if args.json:
        written = write_json({"machine": machine, "quick": args.quick, "elapsed_s": elapsed,
                              "rows": rows_to_json(rows)}, args.json)
        if written is not None:
            print(f"wrote {written}")
    return 1 if any(r.variant == "error" for r in rows) else 0
