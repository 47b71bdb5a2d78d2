"""``avis bench [--quick] [--json OUT] [--case NAME ...]``: the benchmark table (tools/bench.py)."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from avis.cli.common import to_jsonable


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from avis.bench.cases import CASES

    parser.add_argument("--quick", action="store_true", help="short runs: a smoke test (under a minute)")
    parser.add_argument("--json", metavar="OUT", help="also write the rows as JSON")
    parser.add_argument("--case", action="append", choices=sorted(CASES), help="run only this case (repeatable)")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from avis.bench.cases import CASES, format_table, machine_description, rows_to_json, run_cases

    names = args.case or list(CASES)
    t0 = time.perf_counter()
    rows = []
    with tqdm(names, desc="bench", unit="case", file=sys.stderr, leave=False) as bar:
        for name in bar:
            bar.set_postfix_str(name)
            rows.extend(run_cases([name], quick=args.quick))
    elapsed = time.perf_counter() - t0
    machine = machine_description()
    print(f"machine: {machine}")
    print(f"mode: {'quick' if args.quick else 'full'}; {elapsed:.1f} s")
    print(format_table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(to_jsonable({"machine": machine, "quick": args.quick,
                                                           "elapsed_s": elapsed, "rows": rows_to_json(rows)}),
                                              indent=2))
        print(f"wrote {args.json}")
    return 1 if any(r.variant == "error" for r in rows) else 0
