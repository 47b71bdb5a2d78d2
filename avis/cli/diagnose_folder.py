"""``avis diagnose DIR/``: every recording of a folder, one task per file on dask.distributed.

A LocalCluster by default (``--scheduler`` / ``DASK_SCHEDULER_ADDRESS`` for a real cluster,
``--scheduler serial`` for this process). Prints the summary table (file, verdict, findings,
final residual) in file-name order and each file's error on stderr; ``--json`` writes the whole
folder document (avis-diagnosis-folder/1: the table's rows, each with its avis-diagnosis/1
document). Exit status 0 when every file was diagnosed, 2 when any could not be (the others are
diagnosed all the same).
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from avis.cli.common import fail


def run_folder(args: argparse.Namespace) -> int:
    """Diagnose the folder ``args.recording`` (module docstring)."""
    from pathlib import Path

    from avis.atomic import write_json_atomic
    from avis.cli.batch_options import open_map
    from avis.config import is_rig_file
    from avis.errors import InputError
    from avis.jsonable import to_jsonable
    from avis.tools.diagnosis.folder import (FileDiagnosis, FolderDiagnoser, folder_summary, recordings_in,
                                            summary_table)

    if args.report:
        return fail(f"--report writes one recording's report; for the folder {args.recording} use --json")
    if args.config and is_rig_file(args.config):
        return fail(f"--config {args.config}: a rig file diagnoses one recording at a time, not a folder")
    to_stdout = args.json == "-"
    out_json = Path(args.json) if args.json and not to_stdout else None
    if out_json is not None and out_json.is_dir():
        return fail(f"--json {out_json}: is a directory")
    t0 = time.perf_counter()
    try:
        files = recordings_in(args.recording)
    except InputError as exc:
        return fail(str(exc))
    with open_map(args, "diagnose", quiet=args.quiet, chunk=1) as m:  # one task per file
        where = m.where.describe()
        # A file whose task failed outright (its workers lost too often) is its row's error.
        got = m.each(FolderDiagnoser(args.config), [str(f) for f in files])
    rows = [r if isinstance(r, FileDiagnosis) else FileDiagnosis(str(f), error=f"the task failed: {type(r).__name__}: {r}")
            for f, r in zip(files, got)]
    doc = folder_summary(rows, where)
    if out_json is not None:
        try:
            write_json_atomic(out_json, doc)
        except OSError as exc:
            return fail(f"cannot write the folder diagnosis: {exc}")
    if to_stdout:
        json.dump(to_jsonable(doc), sys.stdout, indent=2)
        sys.stdout.write("\n")
    out = sys.stderr if to_stdout else sys.stdout
    if not args.quiet:
        print(summary_table(rows), file=out)
        print(f"{doc['diagnosed']} of {len(rows)} recordings diagnosed on {where}"
              + (f", wrote {out_json}" if out_json is not None else "") + f" ({time.perf_counter() - t0:.1f} s)",
              file=out)
    for r in rows:
        if not r.ok:
            msg = r.error if (r.error or "").startswith(r.file) else f"{r.file}: {r.error}"
            print(f"avis: error: {msg}", file=sys.stderr)
    return 0 if all(r.ok for r in rows) else 2
