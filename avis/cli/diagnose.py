"""``avis diagnose REC.csv [--config CONFIG.yaml] [--json OUT.json | --json -] [--report DIR [--report-format md]]``.

Follows shared/docs/diagnosis-contract.md: exit status 0 when the diagnosis ran (whatever it
found), 2 for unusable input with a message saying what and where; nothing is written on
failure except the message (the JSON and the report are written to temporary files and moved
into place only when everything succeeded).

``avis diagnose DIR/ [--scheduler ADDRESS] [--workers N]``: every recording of the folder, one task
per file on dask.distributed, and a summary table (:mod:`avis.cli.diagnose_folder`).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from avis.atomic import write_json_atomic
from avis.cli.common import add_config_argument, busy, fail, progress_wanted, to_jsonable


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="REC.csv", help="recording (avis-recording/1, with its .yaml sidecar), "
                                                           "or a folder: every recording in it")
    add_config_argument(parser, from_recording=True)  # a payload file, or a rig file (avis-rig/1)
    parser.add_argument("--json", metavar="OUT.json", default=None,
                        help="write the avis-diagnosis/1 document here ('-': to stdout, nothing else printed there)")
    parser.add_argument("--report", metavar="DIR", default=None,
                        help="write the human report here: one self-contained index.html (images inline), PNGs beside")
    parser.add_argument("--report-format", choices=("html", "md"), default="html",
                        help="report as one self-contained HTML file (default) or Markdown with PNGs beside it")
    parser.add_argument("--quiet", action="store_true", help="no progress bar and no summary on the terminal")
    from avis.cli.batch_options import add_batch_arguments

    add_batch_arguments(parser, "with a folder: diagnose its files")
    parser.add_argument("--validate", metavar="REC2.csv", default=None,
                        help="rig files: also score the models fitted on REC.csv on this second recording of the rig")


def run(args: argparse.Namespace) -> int:
    if Path(args.recording).is_dir():
        from avis.cli.diagnose_folder import run_folder

        return run_folder(args)
    from avis.config import is_rig_file

    if is_rig_file(args.config):  # a rig configuration (avis-rig/1): one input, one output
        from avis.cli.rig import run_diagnose

        return run_diagnose(args)

    from avis.errors import InputError
    from avis.tools.identification.context import checked_payload

    if getattr(args, "validate", None):
        return fail("--validate scores a rig model on a second recording: it needs a rig file (avis-rig/1) as --config")

    t0 = time.perf_counter()  # the time printed at the end is the command's wall time
    try:
        # The recording's own payload unless --config overrides it; another payload's file is refused.
        payload = checked_payload(args.recording, args.config)
    except InputError as exc:
        return fail(str(exc))
    from avis.tools.diagnosis.diagnose import DiagnosisError, diagnose

    to_stdout = args.json == "-"
    out_json = Path(args.json) if args.json and not to_stdout else None
    if out_json is not None and out_json.exists() and out_json.is_dir():
        return fail(f"--json {out_json}: is a directory")
    try:
        diag = diagnose(args.recording, payload.table, progress=progress_wanted(args.quiet), payload=payload.name)
    except DiagnosisError as exc:
        return fail(str(exc))
    diag.json["config"] = payload.path
    diag.json["payload_source"] = payload.source
    index = None
    try:  # the JSON lands last, and whole: a failed report leaves no JSON that claims one
        if args.report:
            from avis.tools.plots.diagnosis_report import write_report

            with busy("writing the report", quiet=args.quiet):
                index = write_report(diag, args.report, args.report_format)
        if out_json is not None:
            write_json_atomic(out_json, diag.json)
    except OSError as exc:
        return fail(f"cannot write the diagnosis: {exc}")
    if to_stdout:
        json.dump(to_jsonable(diag.json), sys.stdout, indent=2)
        sys.stdout.write("\n")
    out = sys.stderr if to_stdout else sys.stdout
    if not args.quiet:
        print(diag.json["verdict"], file=out)
        wrote = [str(p) for p in (out_json, index) if p is not None]
        print((f"wrote {' and '.join(wrote)} " if wrote else "") + f"({time.perf_counter() - t0:.1f} s)", file=out)
    return 0


if __name__ == "__main__":  # pragma: no cover
    from avis.cli.main import main

    sys.exit(main(["diagnose", *sys.argv[1:]]))
