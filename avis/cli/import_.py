"""``avis import SRC.csv --out REC.csv --map V1=u1,V2=x1 --rate HZ``: another system's CSV -> a recording.

    avis import SRC.csv --out REC.csv --map SRC=DEST[,...] (--rate HZ | --time COLUMN)
                [--scale DEST=FACTOR,...] [--units DEST=UNIT,...] [--delimiter C] [--no-header]
                [--notes TEXT]

Writes REC.csv and REC.yaml in the interchange format (shared/docs/recording-format.md).
Exit status 0 on success, 2 for unusable input with a message naming the file, line and column.
"""
from __future__ import annotations

import argparse
import sys

from avis.cli.common import add_json_argument, fail, report_result


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", metavar="SRC.csv", help="CSV file from another acquisition system")
    parser.add_argument("--out", metavar="REC.csv", required=True, help="the recording to write (and REC.yaml)")
    parser.add_argument("--map", required=True, metavar="SRC=DEST,...",
                        help="source column -> recording column, e.g. V1=u1,V2=x1 (numbers 1, 2, ... with --no-header)")
    parser.add_argument("--rate", default=None, metavar="HZ", help="sample rate [Hz], a number or a fraction A/B")
    parser.add_argument("--time", default=None, metavar="COLUMN", help="source column holding time [s]")
    parser.add_argument("--scale", default="", metavar="DEST=FACTOR,...",
                        help="calibration: recorded value = FACTOR x source value")
    parser.add_argument("--units", default="", metavar="DEST=UNIT,...", help="units of the recorded values, e.g. u1=V")
    parser.add_argument("--delimiter", default=None, help="cell separator (default: detected among , ; and tab)")
    parser.add_argument("--no-header", action="store_true", help="the file has no header line")
    parser.add_argument("--notes", default=None, help="free text for the sidecar")
    add_json_argument(parser, "what was written (files, columns, rate, rows)")


def run(args: argparse.Namespace) -> int:
    from avis.errors import InputError
    from avis.importer import ImportSpec, import_csv, parse_pairs, parse_rate

    try:
        delim = {"tab": "\t", "\\t": "\t"}.get(args.delimiter, args.delimiter)
        spec = ImportSpec(mapping=parse_pairs(args.map, "--map"),
                          sample_rate_hz=parse_rate(args.rate) if args.rate is not None else None,
                          time_column=args.time, scale=parse_pairs(args.scale, "--scale", float),
                          units=parse_pairs(args.units, "--units"), delimiter=delim, header=not args.no_header,
                          meta={"notes": args.notes} if args.notes else {})
        out = import_csv(args.source, args.out, spec)
    except InputError as exc:
        return fail(str(exc))
    except OSError as exc:
        return fail(f"cannot write {args.out}: {exc}")
    from avis.recording import read_header

    columns, meta = read_header(out)
    doc = {"recording": str(out), "sidecar": str(out.with_suffix(".yaml")), "columns": list(columns),
           "sample_rate_hz": meta.get("sample_rate_hz"), "source": str(args.source)}
    report_result(args, doc, f"wrote {out} and {out.with_suffix('.yaml')}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    from avis.cli.main import main

    sys.exit(main(["import", *sys.argv[1:]]))
