"""``avis export IN OUT``: convert a recording between the CSV interchange format and the HDF5
archive (avis.archive), by the files' suffixes, block by block (any length, bounded memory).

CSV -> archive -> CSV gives the same text: values are stored bit for bit.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from avis.cli.common import CommandError, progress_wanted


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", metavar="IN", help="NAME.csv (with NAME.yaml) or NAME.h5")
    parser.add_argument("dest", metavar="OUT", help="NAME.h5 or NAME.csv (NAME.yaml is written beside it)")
    parser.add_argument("--force", action="store_true", help="replace OUT if it exists")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from avis.archive import ArchiveWriter, is_archive, read_archive_header
    from avis.recording import RecordingWriter, iter_chunks, read_header

    src, dst = Path(args.source), Path(args.dest)
    if is_archive(src) == is_archive(dst):
        raise CommandError(f"{dst}: give one CSV and one archive (.h5/.hdf5), got {src.suffix} -> {dst.suffix}")
    if dst.exists() and not args.force:
        raise CommandError(f"{dst}: exists (pass --force to replace it)")
    t0 = time.perf_counter()
    columns, meta = read_header(src)
    total = read_archive_header(src)[2] if is_archive(src) else None
    rest = {k: v for k, v in meta.items() if k not in ("format", "sample_rate_hz")}
    rate = meta["sample_rate_hz"]
    tmp = dst.with_name(f".{dst.name}.partial")
    writer = ArchiveWriter(tmp, columns, rate, rest) if is_archive(dst) else RecordingWriter(tmp, columns, rate, rest)
    try:
        with writer, tqdm(total=total, unit="rows", unit_scale=True, desc=f"export {src.name}", file=sys.stderr,
                          leave=False, disable=not progress_wanted()) as bar:
            for _, block in iter_chunks(src):
                writer.write_rows(block)
                bar.update(block.shape[0])
        tmp.replace(dst)
        if not is_archive(dst):
            tmp.with_suffix(".yaml").replace(dst.with_suffix(".yaml"))
    finally:
        for p in (tmp, tmp.with_suffix(".yaml")):
            if p.exists():
                p.unlink()
    print(f"wrote {dst} ({writer.rows_written} rows, {dst.stat().st_size / 1e6:.1f} MB; "
          f"{time.perf_counter() - t0:.1f} s)")
    return 0
