"""Identification of long recordings: wall time and peak memory against the recording's length.

A 60 s simulated recording (2 kHz, u, y, b: 13 columns) is repeated end to end, with time
running on, into recordings of several lengths; ``avis identify`` runs on each in its own
process, which reports its peak resident size (``ru_maxrss``). Time linear in length and a
peak that does not grow with it are the claims (streamed analysis,
:mod:`avis.tools.identification.streaming`).
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from avis.bench.cases import Row, _recording
from avis.recording import RecordingWriter, read_recording

#: Runs ``avis`` in-process and prints its own peak resident size [KiB] as JSON on stderr.
_PROBE = ("import json, resource, sys\n"
          "from avis.cli.main import main\n"
          "rc = main(sys.argv[1:])\n"
          "print(json.dumps({'maxrss_kib': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}), file=sys.stderr)\n"
          "sys.exit(rc)\n")


def tiled_recording(base_csv: str, minutes: float, out_csv: str) -> Path:
    """``base_csv`` repeated until ``minutes`` long, time continuing, sidecar kept."""
    base = read_recording(base_csv)
    n_total = int(round(minutes * 60.0 * base.sample_rate_hz))
    meta = {k: v for k, v in base.meta.items() if k not in ("format", "sample_rate_hz")}
    meta["notes"] = f"benchmark: {base_csv} repeated to {minutes:g} min"
    dt = 1.0 / base.sample_rate_hz
    with RecordingWriter(out_csv, base.columns, base.sample_rate_hz, meta) as w:
        done = 0
        while done < n_total:
            block = base.data[: n_total - done].copy()
            block[:, 0] = (done + np.arange(block.shape[0])) * dt
            w.write_rows(block)
            done += block.shape[0]
    return Path(out_csv)


def _identify(rec: str, d: str) -> tuple[float, float, int, str]:
    """Wall time [s], peak resident size [MiB], exit status and last message of ``avis identify``."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _PROBE, "identify", rec, "--json", f"{d}/id.json"],
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    lines = proc.stderr.strip().splitlines()
    try:
        peak_mib = json.loads(lines[-1])["maxrss_kib"] / 1024.0
    except (IndexError, ValueError, KeyError):
        peak_mib = float("nan")
    tail = [ln for ln in lines if not ln.startswith("{")][-1:] or [""]
    return wall, peak_mib, proc.returncode, tail[0]


def _archive_row(csv: str, minutes: float, d: str) -> Row:
    """The same recording as an HDF5 archive (avis export), identified from the archive."""
    h5 = f"{d}/long_{minutes:g}.h5"
    subprocess.run([sys.executable, "-m", "avis", "export", csv, h5], capture_output=True, check=True)
    wall, peak, rc, msg = _identify(h5, d)
    size = Path(h5).stat().st_size
    rows_n = int(round(minutes * 60 * 2000))
    note = (f"{size / 1e6:.0f} MB archive ({size / rows_n:.0f} bytes/row vs {Path(csv).stat().st_size / rows_n:.0f} "
            f"in CSV); peak resident {peak:.0f} MiB")
    if rc != 0:
        note = f"exit {rc}: {msg}; " + note
    Path(h5).unlink()
    return Row(f"avis identify, {minutes:g} min at 2 kHz, 13 columns (HDF5 archive)",
               "wall time" if rc == 0 else "error", value=wall, unit="s", note=note)


def long_recording_rows(quick: bool) -> list[Row]:
    """``avis identify`` on 1, 2, 4 min (quick) or 10, 30, 60 min (full) of 2 kHz recording."""
    lengths = (1.0, 2.0, 4.0) if quick else (10.0, 30.0, 60.0)
    rows: list[Row] = []
    with tempfile.TemporaryDirectory() as d:
        base = _recording(60.0 if not quick else 20.0, d)
        walls, peaks = [], []
        for minutes in lengths:
            rec = str(tiled_recording(base, minutes, f"{d}/long_{minutes:g}.csv"))
            size_mb = Path(rec).stat().st_size / 1e6
            wall, peak_mib, rc, msg = _identify(rec, d)
            note = f"{size_mb:.0f} MB CSV; peak resident {peak_mib:.0f} MiB (target < 500 MiB)"
            if rc != 0:
                note = f"exit {rc}: {msg}; " + note
            walls.append(wall)
            peaks.append(peak_mib)
            rows.append(Row(f"avis identify, {minutes:g} min at 2 kHz, 13 columns (streamed)",
                            "wall time" if rc == 0 else "error", value=wall, unit="s", note=note))
            if minutes == lengths[-1]:
                rows.append(_archive_row(rec, minutes, d))
            Path(rec).unlink()
        # Time = fixed part (start-up, model updating on the FRF) + reading and averaging,
        # which must grow linearly: a straight line through the three lengths, and how far the
        # points sit from it.
        slope, fixed = np.polyfit(lengths, walls, 1)
        worst = max(abs(w - (fixed + slope * m)) / w for w, m in zip(walls, lengths))
        rows.append(Row("avis identify, time against length", "line through the runs", value=slope, unit="s/min",
                        note=f"fixed part {fixed:.1f} s; points within {100 * worst:.0f} % of the line; peak "
                             f"resident {min(peaks):.0f}-{max(peaks):.0f} MiB over {lengths[0]:g}-{lengths[-1]:g} min"))
    return rows
