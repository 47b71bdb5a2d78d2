"""Import a plain CSV file from another acquisition system into the interchange format.

Real acquisition software writes CSV files that the interchange reader (:mod:`avis.recording`)
rightly refuses: quoted header cells, a trailing delimiter on every line, columns that are
mostly empty (overload flags written once), no time column, volts instead of newtons,
semicolons or tabs, a byte-order mark, comment lines above the header. :func:`import_csv`
reads such a file with the standard :mod:`csv` module, keeps only the mapped columns, converts
them with their calibration factors, and writes ``NAME.csv`` + ``NAME.yaml`` through
:func:`avis.recording.write_recording`, so the result is exactly what the runtime would write.

What it never does is guess a number: a mapped cell that is empty or not a number, a line
too short for the mapped columns, or a time column that is not uniform is an
:class:`ImportCsvError` naming the source file, its line and its column (header name).
"""
from __future__ import annotations

import csv
import io
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from avis.errors import InputError, LocatedError
from avis.recording import FORMAT, TIME_STEP_RTOL, RecordingError, open_regular, write_recording

#: Largest source file `avis import` reads [bytes] (it holds the text and the samples at once).
MAX_IMPORT_BYTES = 1 << 30

#: Destination names: a letter prefix and a channel number (u1, x1, y3, b1), or any word.
_DEST = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")


class ImportCsvError(LocatedError):
    """A source CSV cannot be imported; the message names file, line and column."""

    def __init__(self, message: str, file: str, line: int | None = None, column: str | None = None):
        self.column = column
        super().__init__(message, file, line, item_label="column", item=column)


@dataclass(frozen=True)
class ImportSpec:
    """How to read the source file.

    Attributes
    ----------
    mapping : dict
        Source column (header name, or 1-based number as text without a header) -> destination
        column of the recording (``u1``, ``x1``, ...), in output order.
    sample_rate_hz : float or None
        Required unless ``time_column`` is given (then checked against it when both are).
    time_column : str or None
        Source column holding time in seconds; must be uniform.
    scale : dict
        Destination -> calibration factor (recorded value = factor x source value).
    units : dict
        Destination -> unit of the recorded value (written to the sidecar's ``units``).
    delimiter : str or None
        None: detected among ``,`` ``;`` and tab from the header line.
    header : bool
        False when the file has no header line (columns are then named 1, 2, ...).
    meta : dict
        Further sidecar keys (mode, excitation, notes, ...).
    """

    mapping: Mapping[str, str]
    sample_rate_hz: float | None = None
    time_column: str | None = None
    scale: Mapping[str, float] = field(default_factory=dict)
    units: Mapping[str, str] = field(default_factory=dict)
    delimiter: str | None = None
    header: bool = True
    meta: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.mapping:
            raise InputError("import: map at least one source column to a recording column (e.g. V1=u1)")
        dests = list(self.mapping.values())
        for d in dests:
            if not _DEST.fullmatch(d) or d == "t":
                raise InputError(f"import: {d!r} is not a usable recording column name (a word such as u1 or x1, "
                                 "not 't')")
        dup = sorted({d for d in dests if dests.count(d) > 1})
        if dup:
            raise InputError(f"import: recording column(s) {', '.join(dup)} mapped twice")
        for d, f in self.scale.items():
            if d not in dests:
                raise InputError(f"import: scale for {d!r}, which no source column is mapped to")
            if not math.isfinite(f) or f == 0:
                raise InputError(f"import: scale for {d!r} must be a finite non-zero number, got {f!r}")
        for d in self.units:
            if d not in dests:
                raise InputError(f"import: unit for {d!r}, which no source column is mapped to")
        if self.sample_rate_hz is None and self.time_column is None:
            raise InputError("import: give the sample rate (the file has no time column named)")
        if self.sample_rate_hz is not None and not (math.isfinite(self.sample_rate_hz) and self.sample_rate_hz > 0):
            raise InputError(f"import: the sample rate must be a positive number, got {self.sample_rate_hz!r}")
        if self.delimiter is not None and len(self.delimiter) != 1:
            raise InputError(f"import: the delimiter must be one character, got {self.delimiter!r}")


def _split_lines(text: str) -> list[tuple[int, str]]:
    """(1-based line number, text) of every line that is not blank and not a ``#`` comment."""
    return [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]


def _delimiter(line: str, name: str, lineno: int) -> str:
    counts = {d: line.count(d) for d in (",", ";", "\t")}
    best = max(counts, key=counts.get)  # type: ignore[arg-type]
    if counts[best] == 0:
        raise ImportCsvError("holds one column only (no ',', ';' or tab); a recording needs an input and an output",
                             name, lineno)
    return best


def _number(cell: str) -> float | None:
    text = cell.strip()
    return float(text) if _NUMBER.fullmatch(text) else None


def import_csv(src: str | Path, dest: str | Path, spec: ImportSpec) -> Path:
    """Convert ``src`` into the recording ``dest`` (``dest`` and its ``.yaml`` sidecar).

    Returns
    -------
    Path
        The written CSV.

    Raises
    ------
    ImportCsvError
        Naming the source file, line and column of the first problem. Nothing is written then.
    """
    name = str(src)
    try:
        fh = open_regular(src, "CSV to import")
    except RecordingError as exc:
        raise ImportCsvError(exc.reason, name) from None
    try:
        with fh:
            size = os.fstat(fh.fileno()).st_size
            if size > MAX_IMPORT_BYTES:
                raise ImportCsvError(f"is {size / 2**30:.2f} GiB; avis import reads at most "
                                     f"{MAX_IMPORT_BYTES / 2**30:g} GiB at once: split the file", name)
            text = fh.read(MAX_IMPORT_BYTES + 1).decode("utf-8-sig")
    except OSError as exc:
        raise ImportCsvError(f"cannot read: {exc.strerror or exc}", name) from None
    except UnicodeDecodeError as exc:
        raise ImportCsvError(f"is not UTF-8 text (byte {exc.start})", name) from None
    lines = _split_lines(text)
    if not lines:
        raise ImportCsvError("is empty", name, 1)
    delim = spec.delimiter or _delimiter(lines[0][1], name, lines[0][0])
    rows = list(csv.reader(io.StringIO("\n".join(ln for _, ln in lines)), delimiter=delim))
    numbers = [n for n, _ in lines]
    if len(rows) != len(numbers):  # a quoted cell spanning lines
        raise ImportCsvError("has a quoted cell that spans lines", name, None)
    if spec.header:
        head_no, header, body, body_nos = numbers[0], [c.strip() for c in rows[0]], rows[1:], numbers[1:]
    else:
        width = max(len(r) for r in rows)
        head_no, header, body, body_nos = None, [str(i + 1) for i in range(width)], rows, numbers
    # A trailing delimiter gives the header a last, empty name: ignore that column if it is empty.
    for i, h in enumerate(header):
        if not h and i != len(header) - 1:
            raise ImportCsvError(f"header cell {i + 1} is empty", name, head_no)
    named = [h for h in header if h]
    dup = sorted({h for h in named if named.count(h) > 1})
    if dup:
        raise ImportCsvError("appears twice in the header", name, head_no, dup[0])
    wanted = list(spec.mapping) + ([spec.time_column] if spec.time_column else [])
    for w in wanted:
        if w not in named:
            raise ImportCsvError(f"no such column in the header (columns: {', '.join(named)})", name, head_no, w)
    if not body:
        raise ImportCsvError("has no data lines", name, (head_no or 0) + 1)
    index = {h: i for i, h in enumerate(header) if h}
    cols = {w: np.empty(len(body)) for w in wanted}
    for r, (row, lineno) in enumerate(zip(body, body_nos)):
        for w in wanted:
            j = index[w]
            if j >= len(row):
                raise ImportCsvError(f"line has {len(row)} cells, column {j + 1} is missing", name, lineno, w)
            value = _number(row[j])
            if value is None:
                what = "is empty" if not row[j].strip() else f"is not a number: {row[j].strip()!r}"
                raise ImportCsvError(what, name, lineno, w)
            if not math.isfinite(value):
                raise ImportCsvError(f"is not finite: {row[j].strip()!r}", name, lineno, w)
            cols[w][r] = value
    rate = _rate(spec, cols, body_nos, name)
    n = len(body)
    out_cols = ["t"] + list(spec.mapping.values())
    data = np.empty((n, len(out_cols)))
    data[:, 0] = np.arange(n) / rate
    for c, (s, d) in enumerate(spec.mapping.items(), start=1):
        data[:, c] = cols[s] * float(spec.scale.get(d, 1.0))
    meta: dict[str, object] = {"format": FORMAT, "sample_rate_hz": rate, "mode": "open_loop", "controller": None,
                               "excitation": [d for d in spec.mapping.values() if d.startswith("u")],
                               "payload": None, "notes": f"imported from {Path(src).name}"}
    meta.update(dict(spec.meta))
    meta["imported_from"] = {"file": Path(src).name, "columns": dict(spec.mapping)}
    if spec.units:
        meta["units"] = dict(spec.units)
    if spec.scale:
        # Already applied to the values: recorded so, and under its own key, so no reader applies it twice.
        meta["calibration_applied"] = {d: float(f) for d, f in spec.scale.items()}
    return write_recording(dest, out_cols, data, rate, meta)


def _rate(spec: ImportSpec, cols: dict[str, np.ndarray], nos: list[int], name: str) -> float:
    if spec.time_column is None:
        return float(spec.sample_rate_hz)  # type: ignore[arg-type]
    t = cols[spec.time_column]
    if t.size < 2:
        raise ImportCsvError("needs at least two samples to give a sample rate", name, nos[0], spec.time_column)
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = int(bad[0])
        raise ImportCsvError(f"time is not strictly increasing ({t[i]!r} then {t[i + 1]!r})", name, nos[i + 1],
                             spec.time_column)
    step = float(np.median(dt))
    off = np.flatnonzero(np.abs(dt - step) > TIME_STEP_RTOL * step)
    if off.size:
        i = int(off[0])
        raise ImportCsvError(f"time step {dt[i]:.6g} s differs from the median step {step:.6g} s (non-uniform "
                             "time: resample it first)", name, nos[i + 1], spec.time_column)
    rate = 1.0 / float(np.mean(dt))
    if spec.sample_rate_hz is not None and abs(rate - spec.sample_rate_hz) > TIME_STEP_RTOL * spec.sample_rate_hz:
        raise ImportCsvError(f"gives {rate:.6g} Hz, the stated sample rate is {spec.sample_rate_hz:.6g} Hz", name,
                             nos[0], spec.time_column)
    return float(spec.sample_rate_hz) if spec.sample_rate_hz is not None else rate


def parse_pairs(text: str, what: str, value=str) -> dict:
    """``a=b,c=d`` -> {a: b, c: d} (values converted by ``value``); an :class:`InputError` names the pair."""
    out: dict = {}
    for item in (p for p in text.split(",") if p.strip()):
        key, sep, val = item.partition("=")
        if not sep or not key.strip() or not val.strip():
            raise InputError(f"{what}: expected NAME=VALUE pairs separated by commas, got {item!r}")
        try:
            out[key.strip()] = value(val.strip())
        except ValueError:
            raise InputError(f"{what}: {val.strip()!r} in {item!r} is not a number") from None
    return out


def parse_rate(text: str) -> float:
    """A sample rate in Hz, as a number or a fraction such as ``10000000/16384``."""
    num, sep, den = text.partition("/")
    try:
        rate = float(num) / float(den) if sep else float(num)
    except (ValueError, ZeroDivisionError):
        raise InputError(f"--rate: expected a number of Hz or a fraction A/B, got {text!r}") from None
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(f"--rate: must be positive, got {text!r}")
    return rate
