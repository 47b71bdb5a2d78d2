"""``avis export IN OUT``: convert a recording between the CSV interchange format and the HDF5
archive (avis.archive), by the files' suffixes, block by block (any length, bounded memory); or
write a recording or a UFF 58 FRF file as a MATLAB file (``OUT.mat``: avis.matfile).

CSV -> archive -> CSV gives the same text: values are stored bit for bit; so does the MAT file.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from avis.cli.common import CommandError, add_json_argument, progress_wanted, report_result


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", metavar="IN", help="NAME.csv (with NAME.yaml), NAME.h5, or FRF.uff (to .mat only)")
    parser.add_argument("dest", metavar="OUT", help="NAME.h5, NAME.csv (NAME.yaml is written beside it) or NAME.mat (MATLAB)")
    parser.add_argument("--force", action="store_true", help="replace OUT if it exists")
    add_json_argument(parser, "what was written (file, rows, bytes)")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from avis.archive import ArchiveWriter, is_archive, read_archive_header
    from avis.recording import RecordingWriter, iter_chunks, read_header

    src, dst = Path(args.source), Path(args.dest)
    if dst.exists() and not args.force:
        raise CommandError(f"{dst}: exists (pass --force to replace it)")
    if dst.suffix.lower() == ".mat":
        return _to_mat(src, dst, args)
    if is_archive(src) == is_archive(dst):
        raise CommandError(f"{dst}: give one CSV and one archive (.h5/.hdf5), or OUT.mat, got {src.suffix} -> {dst.suffix}")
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
    size = dst.stat().st_size
    report_result(args, {"source": str(src), "written": str(dst), "rows": writer.rows_written, "bytes": size},
                  f"wrote {dst} ({writer.rows_written} rows, {size / 1e6:.1f} MB; {time.perf_counter() - t0:.1f} s)")
    return 0


def _to_mat(src: Path, dst: Path, args: argparse.Namespace) -> int:
    """A recording or a UFF 58 FRF file as MAT v5."""
    t0 = time.perf_counter()
    if src.suffix.lower() in (".uff", ".unv"):
        from avis.tools.identification.frf_mat import write_frf_mat
        from avis.tools.identification.uff import read_uff

        frf = read_uff(src)
        write_frf_mat(dst, frf)
        what = f"FRF {frf.H.shape[1]} x {frf.H.shape[2]}, {frf.freqs_hz.size} lines"
        doc = {"frf_outputs": frf.H.shape[1], "frf_inputs": frf.H.shape[2], "lines": int(frf.freqs_hz.size)}
    else:
        from avis.matfile import write_recording_mat

        rows = write_recording_mat(src, dst)[1]
        what = f"{rows} rows"
        doc = {"rows": rows}
    size = dst.stat().st_size
    report_result(args, {"source": str(src), "written": str(dst), **doc, "bytes": size},
                  f"wrote {dst} ({what}, {size / 1e6:.1f} MB; {time.perf_counter() - t0:.1f} s)")
    return 0
