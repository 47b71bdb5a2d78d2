"""The recording interchange format, version 1 (shared/docs/recording-format.md): read and write.

A recording is ``NAME.csv`` (header line, then one sample per line) beside ``NAME.yaml`` (what
the samples mean). The reader validates everything the format document lists and names the
file, line and column of the first problem; it never guesses. The writer streams rows so the
runtime's recorder can append blocks and flush without holding a whole recording in memory.
"""
from __future__ import annotations

import io
import itertools
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np
import yaml

from avis import kernels
from avis.errors import LocatedError, yaml_problem
from avis.files import NotRegularFile, open_regular_fd
from avis.units import factor_row, stated_conversion

FORMAT = "avis-recording/1"
KNOWN_PREFIXES = ("u", "y", "b", "x", "e")
#: Relative tolerance on each time step: the writer prints t with 10 significant digits.
TIME_STEP_RTOL = 1e-3


class RecordingError(LocatedError):
    """A recording is not in the interchange format. The message names file, line and column."""

    def __init__(self, message: str, file: str, line: int | None = None, column: str | None = None):
        self.column = column
        super().__init__(message, file, line, item_label="column", item=column)


#: Most columns a recording may have (the table's full set is 19; other rigs a few dozen).
MAX_COLUMNS = 4096
#: Longest line of a recording [characters]: a header of MAX_COLUMNS names, or a row of them.
MAX_LINE_CHARS = 64 * MAX_COLUMNS
#: Largest sidecar [bytes] (the runtime's are under 2 kB).
MAX_SIDECAR_BYTES = 1 << 20
#: Largest recording read whole into memory [bytes of file] (8 bytes a value: about half of a
#: CSV's text). Longer ones stream (avis identify and diagnose do) or go to HDF5 (avis export).
MAX_IN_MEMORY_BYTES = 4 << 30


def open_regular(path: str | Path, what: str = "recording") -> io.BufferedReader:
    """A regular file opened for reading, after links are resolved, without ever blocking.

    A FIFO would block the reader forever and ``/dev/zero`` (or a link to it) would never end:
    both, devices, directories and sockets are refused before a byte is read.

    Parameters
    ----------
    path : str or Path
        The file.
    what : str
        What it is, for the message.

    Returns
    -------
    io.BufferedReader
        The open file (binary; wrap it for text).

    Raises
    ------
    RecordingError
        Naming the file and what it is instead of a regular file.
    """
    try:
        return os.fdopen(open_regular_fd(path, f"a {what}"), "rb")
    except NotRegularFile as exc:
        raise RecordingError(exc.reason.replace("cannot read file:", "cannot read:"), str(path)) from None


def _text(path: str | Path) -> io.TextIOWrapper:
    """A recording's CSV as text (a spreadsheet's byte-order mark is fine), opened by :func:`open_regular`."""
    return io.TextIOWrapper(open_regular(path), encoding="utf-8-sig", newline=None)


def _bounded_lines(fh: io.TextIOWrapper, name: str, first_line: int) -> Iterator[str]:
    """The file's lines, each at most :data:`MAX_LINE_CHARS` (a longer one is refused, never read whole)."""
    n = first_line
    while line := fh.readline(MAX_LINE_CHARS + 1):
        if len(line) > MAX_LINE_CHARS:
            raise RecordingError(f"is longer than {MAX_LINE_CHARS} characters (at most {MAX_COLUMNS} columns of a "
                                 "number each)", name, n)
        yield line
        n += 1


@dataclass(frozen=True)
class Recording:
    """Samples and meaning of one recording.

    Attributes
    ----------
    path : str
        The CSV file.
    sample_rate_hz : float
    columns : tuple of str
        Column names in file order, ``t`` first.
    data : ndarray, shape (n, len(columns))
    meta : dict
        The YAML sidecar, unknown keys kept.
    """

    path: str
    sample_rate_hz: float
    columns: tuple[str, ...]
    data: np.ndarray = field(repr=False)
    meta: dict[str, Any] = field(default_factory=dict)

    def has(self, name: str) -> bool:
        return name in self.columns

    def column(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"{self.path}: no column {name!r} (columns: {', '.join(self.columns)})") from None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.column(name)

    @property
    def t(self) -> np.ndarray:
        return self.data[:, 0]

    @property
    def n_samples(self) -> int:
        return self.data.shape[0]

    def signals(self, prefix: str) -> np.ndarray | None:
        """Columns prefix1..prefix4 stacked, shape (n, 4), or None when any is missing."""
        names = [f"{prefix}{i}" for i in range(1, 5)]
        if not all(n in self.columns for n in names):
            return None
        return np.column_stack([self.column(n) for n in names])

    @property
    def excitation(self) -> list[str]:
        return list(self.meta.get("excitation") or [])


def sidecar_path(csv_path: str | Path) -> Path:
    return Path(csv_path).with_suffix(".yaml")


def read_meta(csv_path: str | Path) -> dict[str, Any]:
    """Read and check ``NAME.yaml``: ``format`` exactly avis-recording/1, a positive sample rate."""
    ypath = sidecar_path(csv_path)
    name = str(ypath)
    try:
        fh = open_regular(ypath, "sidecar")
    except RecordingError as exc:
        if not ypath.exists():
            raise RecordingError(f"cannot read the recording's sidecar: {exc.reason.removeprefix('cannot read: ')}",
                                 name) from None
        raise
    try:
        with fh:
            raw = fh.read(MAX_SIDECAR_BYTES + 1)
    except OSError as exc:
        raise RecordingError(f"cannot read the recording's sidecar: {exc.strerror or exc}", name) from None
    if len(raw) > MAX_SIDECAR_BYTES:
        raise RecordingError(f"is larger than {MAX_SIDECAR_BYTES} bytes: not a recording's sidecar", name)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RecordingError(f"is not UTF-8 text (byte {exc.start})", name) from None
    try:
        # One parse: the node tree (for the keys' lines) and the data built from it, as
        # yaml.safe_load builds it (get_single_node + construct_document), not a second parse.
        loader = yaml.SafeLoader(text)
        try:
            node = loader.get_single_node()
            meta = loader.construct_document(node) if node is not None else None
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as exc:
        message, line = yaml_problem(exc)
        raise RecordingError(message, name, line) from None
    except yaml.YAMLError as exc:
        raise RecordingError(f"is not valid YAML: {exc}", name) from None
    except RecursionError:
        raise RecordingError("nests too deep to be a recording's sidecar", name) from None
    if not isinstance(meta, dict):
        raise RecordingError("must be a mapping of keys", name, 1)
    lines = {str(k.value): k.start_mark.line + 1 for k, _ in node.value} if node is not None else {}
    if "format" not in meta:
        raise RecordingError(f"key 'format' is missing (must be {FORMAT})", name, 1)
    if meta["format"] != FORMAT:
        raise RecordingError(f"key 'format' must be {FORMAT}, got {meta['format']!r}", name, lines.get("format"))
    if "sample_rate_hz" not in meta or meta["sample_rate_hz"] is None:
        raise RecordingError("key 'sample_rate_hz' is missing", name, 1)
    rate = meta["sample_rate_hz"]
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
        raise RecordingError(f"key 'sample_rate_hz' must be a positive number, got {rate!r}", name,
                             lines.get("sample_rate_hz"))
    meta["sample_rate_hz"] = float(rate)
    return meta


#: Rows parsed per block: the reader's memory beyond the result is one block of text.
CHUNK_ROWS = 65536


def read_header(csv_path: str | Path) -> tuple[tuple[str, ...], dict[str, Any]]:
    """The column names and the checked sidecar of a recording, without reading its samples.

    Raises
    ------
    RecordingError
        The CSV is missing or unreadable, the header is empty, lacks ``t`` first, has an empty or
        a duplicate column name; or the sidecar is not acceptable (:func:`read_meta`).
    """
    if _is_archive(csv_path):
        from avis.archive import read_archive_header

        columns, meta, _ = read_archive_header(csv_path)
        return columns, meta
    name = str(csv_path)
    try:
        with _text(csv_path) as fh:
            first = next(_bounded_lines(fh, name, 1), "")
    except OSError as exc:
        # The CSV first: a missing recording is reported as missing, not as a missing sidecar.
        raise RecordingError(f"cannot read: {exc.strerror or exc}", name) from None
    except UnicodeDecodeError as exc:
        raise RecordingError(f"is not UTF-8 text (byte {exc.start})", name, 1) from None
    meta = read_meta(csv_path)
    if not first.strip():
        raise RecordingError("has no header line", name, 1)
    columns = tuple(c.strip() for c in first.rstrip("\r\n").split(","))
    if len(columns) > MAX_COLUMNS:
        raise RecordingError(f"has {len(columns)} columns; a recording may have at most {MAX_COLUMNS}", name, 1)
    if columns[0] != "t":
        raise RecordingError(f"the first column must be 't', got {columns[0]!r}", name, 1, columns[0])
    for i, c in enumerate(columns):
        if not c:
            raise RecordingError(f"column {i + 1} has an empty name", name, 1)
        if columns.index(c) != i:
            raise RecordingError("appears twice in the header", name, 1, c)
    return columns, meta


def iter_chunks(csv_path: str | Path, chunk_rows: int = CHUNK_ROWS, *, si: bool = False
                ) -> Iterator[tuple[int, np.ndarray]]:
    """Validated samples of a recording, block by block: ``(first_row_index, block)``.

    Every check of :func:`read_recording` is made, across block boundaries too (uniform time
    runs on from one block into the next), so a tool that streams a long recording refuses the
    same files with the same messages and never holds more than one block.

    Parameters
    ----------
    csv_path : str or Path
    chunk_rows : int
        Rows per block (the last block may be shorter).
    si : bool
        Convert every signal column to SI by the sidecar's ``units`` and ``calibration``
        (:mod:`avis.units`; a unit that cannot be converted is refused before any row is read).

    Yields
    ------
    start : int
        Index of the block's first sample (0-based; file line = start + 2).
    block : ndarray, shape (m, len(columns))
    """
    if chunk_rows < 2:
        raise ValueError(f"chunk_rows must be >= 2, got {chunk_rows}")
    if si:
        columns, meta = read_header(csv_path)
        row = factor_row(meta, columns, _meta_where(csv_path))
        for start, block in iter_chunks(csv_path, chunk_rows):
            yield start, block if row is None else block * row
        return
    if _is_archive(csv_path):
        from avis.archive import iter_archive_chunks

        yield from iter_archive_chunks(csv_path, chunk_rows)
        return
    columns, meta = read_header(csv_path)
    name = str(csv_path)
    rate = meta["sample_rate_hz"]
    ncol = len(columns)
    start, last_t = 0, None
    blank_at: int | None = None  # row index of a blank line that only more samples would make inner
    try:
        with _text(csv_path) as fh:
            fh.readline(MAX_LINE_CHARS + 1)  # the header, checked by read_header
            rows = _bounded_lines(fh, name, 2)
            while lines := list(itertools.islice(rows, chunk_rows)):
                # Trailing empty lines are tolerated (an editor's final newline); inside, not.
                tail = len(lines)
                while tail and not lines[tail - 1].strip():
                    tail -= 1
                if tail and blank_at is not None:
                    raise RecordingError("is an empty line between samples", name, blank_at + 2)
                inner = next((i for i in range(tail) if not lines[i].strip()), None)
                if inner is not None:
                    raise RecordingError("is an empty line between samples", name, start + inner + 2)
                if tail < len(lines) and blank_at is None:
                    blank_at = start + tail
                if not tail:
                    continue
                if not lines[tail - 1].endswith(("\n", "\r")) and _cut(lines[tail - 1], ncol):
                    # Only the file's last line can lack its newline: a writer stopped mid-line (a
                    # full disk, a kill). The rows before it are good; the cut one is dropped, said.
                    warnings.warn(f"{name}:{start + tail + 1}: the last line is cut ({len(lines[tail - 1])} "
                                  "characters, no newline): ignored, the rows before it are read", stacklevel=2)
                    tail -= 1
                    if not tail:
                        continue
                block = _parse_block(lines[:tail], columns, name, start)
                if last_t is None:
                    check_time(block[:, 0], rate, name, first_line=start + 2)
                else:
                    check_time(np.concatenate(([last_t], block[:, 0])), rate, name, first_line=start + 1)
                last_t = float(block[-1, 0])
                yield start, block
                start += block.shape[0]
    except UnicodeDecodeError as exc:
        raise RecordingError(f"is not UTF-8 text (byte {exc.start})", name) from None
    except OSError as exc:
        raise RecordingError(f"cannot read: {exc.strerror or exc}", name) from None
    if start == 0:
        raise RecordingError("has no samples", name, 2)


def _meta_where(path: str | Path) -> str:
    """Where a recording's metadata lives, for messages: the sidecar, or the archive itself."""
    return str(path) if _is_archive(path) else str(sidecar_path(path))


def _is_archive(path: str | Path) -> bool:
    """An HDF5 archive (avis.archive) rather than CSV + sidecar, by its suffix."""
    return Path(path).suffix.lower() in (".h5", ".hdf5")


def read_recording(csv_path: str | Path, *, si: bool = False) -> Recording:
    """Read and validate a recording (CSV + YAML sidecar, or an HDF5 archive: avis.archive).

    Parsing runs in numpy's compiled CSV reader block by block (:func:`iter_chunks`); only a
    block that fails is looked at cell by cell, to name the cell.

    Raises
    ------
    RecordingError
        Naming file, line and column: missing/different format, missing sample rate, header
        without ``t`` first, duplicate columns, non-numeric or non-finite cells, ragged lines,
        time that is not strictly increasing and uniform at 1 / sample_rate_hz.
    UnitsError
        With ``si``: a column whose unit the sidecar does not let convert to SI.

    Notes
    -----
    With ``si`` every signal column is converted to SI (:func:`iter_chunks`) and the sidecar
    gains ``si_conversion``, column -> factor applied, for the reports.
    """
    columns, meta = read_header(csv_path)
    if not _is_archive(csv_path):
        size = os.stat(csv_path).st_size
        if size > MAX_IN_MEMORY_BYTES:
            raise RecordingError(f"is {size / 2**30:.1f} GiB; read whole it would take about {size / 2**31:.1f} GiB of "
                                 f"memory (the limit is {MAX_IN_MEMORY_BYTES / 2**30:g} GiB of file): split it, or "
                                 "use a tool that streams it (avis identify, avis diagnose)", str(csv_path))
    if si:
        conv = stated_conversion(meta, columns, _meta_where(csv_path))
        if conv:
            meta = {**meta, "si_conversion": conv}
    blocks = [block for _, block in iter_chunks(csv_path, si=si)]
    data = blocks[0] if len(blocks) == 1 else np.concatenate(blocks)
    return Recording(path=str(csv_path), sample_rate_hz=meta["sample_rate_hz"], columns=columns, data=data,
                     meta=meta)


def _cut(line: str, ncol: int) -> bool:
    """A final line that is not a whole row: too few cells, or a last cell that is no number
    (too many cells is no cut: that row is refused as ragged)."""
    cells = line.split(",")
    if len(cells) != ncol:
        return len(cells) < ncol
    try:
        float(cells[-1])
    except ValueError:
        return True
    return False


def _parse_block(lines: list[str], columns: Sequence[str], name: str, start: int) -> np.ndarray:
    """Rows of one block as floats; on failure, the exact line and column of the first bad cell."""
    ncol = len(columns)
    try:
        data = np.loadtxt(lines, delimiter=",", dtype=float, ndmin=2, comments=None)
        ok = data.shape == (len(lines), ncol)
    except ValueError:
        ok = False
    if not ok:
        for i, ln in enumerate(lines):
            cells = ln.rstrip("\r\n").split(",")
            if len(cells) != ncol:
                raise RecordingError(f"has {len(cells)} cells, the header has {ncol} (ragged line)", name,
                                     start + i + 2)
            for c, cell in enumerate(cells):
                try:
                    # Python's float() also takes "1_000"; the format allows plain decimal / exponent only.
                    if "_" in cell:
                        raise ValueError(cell)
                    float(cell)
                except ValueError:
                    raise RecordingError(f"not a number: {cell.strip()!r}", name, start + i + 2, columns[c]) from None
        raise RecordingError("cannot be parsed as numbers", name, start + 2)  # pragma: no cover - defensive
    finite = np.isfinite(data)
    if not finite.all():
        r, c = map(int, np.argwhere(~finite)[0])
        raise RecordingError(f"non-finite value {lines[r].split(',')[c].strip()!r}", name, start + r + 2, columns[c])
    return data


def check_time(t: np.ndarray, rate_hz: float, name: str, first_line: int = 2) -> None:
    """Strictly increasing, uniform time; ``first_line`` is the file line of ``t[0]``."""
    if t.size < 2:
        return
    dt = np.diff(t)
    nominal = 1.0 / rate_hz
    nonmono = np.flatnonzero(dt <= 0)
    if nonmono.size:
        i = int(nonmono[0])
        raise RecordingError(f"time is not strictly increasing ({t[i]!r} then {t[i + 1]!r})", name,
                             first_line + i + 1, "t")
    off = np.flatnonzero(np.abs(dt - nominal) > TIME_STEP_RTOL * nominal + 1e-9 * np.abs(t[1:]))
    if off.size:
        i = int(off[0])
        raise RecordingError(
            f"time step {dt[i]:.6g} s differs from 1/sample_rate_hz = {nominal:.6g} s (non-uniform time)",
            name, first_line + i + 1, "t")


class RecordingWriter:
    """Stream samples into ``NAME.csv`` + ``NAME.yaml``.

    The sidecar is written first and completely, so a recording cut short by a crash is still
    readable up to its last flushed line.

    Parameters
    ----------
    csv_path : str or Path
    columns : sequence of str
        Column names, ``t`` first.
    sample_rate_hz : float
    meta : mapping, optional
        Further sidecar keys (mode, controller, excitation, payload, notes, ...).
    """

    def __init__(self, csv_path: str | Path, columns: Sequence[str], sample_rate_hz: float,
                 meta: Mapping[str, Any] | None = None):
        columns = tuple(columns)
        if not columns or columns[0] != "t":
            raise ValueError("the first column must be 't'")
        self.path = Path(csv_path)
        self.columns = columns
        self.sample_rate_hz = float(sample_rate_hz)
        sidecar = {"format": FORMAT, "sample_rate_hz": self.sample_rate_hz, "mode": "open_loop",
                   "controller": None, "excitation": [], "payload": None, "notes": ""}
        sidecar.update(dict(meta or {}))
        sidecar["format"], sidecar["sample_rate_hz"] = FORMAT, self.sample_rate_hz
        self.path.parent.mkdir(parents=True, exist_ok=True)
        sidecar_path(self.path).write_text(yaml.safe_dump(sidecar, sort_keys=False), encoding="utf-8")
        self._fh = open(self.path, "w", encoding="utf-8", newline="\n")
        self._fh.write(",".join(columns) + "\n")
        self.rows_written = 0
        # t needs ~10 significant digits for hours of samples at kHz rates; signals keep 9.
        self._precisions = (10,) + (9,) * (len(columns) - 1)
        self._fmt = ",".join(f"%.{p}g" for p in self._precisions)
        self._line = self._fmt + "\n"
        # The compiled formatter (avis.kernels) writes the same text ~3x faster; the recorder's
        # writer runs beside the loop on a 2-core machine, so its cost slows the loop.
        self._format_rows = None if kernels.compiled is None else kernels.compiled.format_rows

    def write_rows(self, rows: np.ndarray) -> None:
        """Append samples, shape (n, len(columns)); values must be finite."""
        rows = np.atleast_2d(np.asarray(rows, dtype=float))
        if rows.shape[1] != len(self.columns):
            raise ValueError(f"rows have {rows.shape[1]} columns, the recording has {len(self.columns)}")
        if rows.size == 0:
            return
        # One %-format over the whole block (the row format repeated n times) is ~1.5x cheaper
        # than np.savetxt's per-row loop and gives the same text; the recorder's writer runs
        # beside the loop on a 2-core machine, so its cost is the loop's cost.
        n = rows.shape[0]
        if self._format_rows is not None:
            self._fh.write(self._format_rows(np.ascontiguousarray(rows), self._precisions))
        else:
            self._fh.write((self._line * n) % tuple(rows.ravel().tolist()))
        self.rows_written += n

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_recording(csv_path: str | Path, columns: Sequence[str], data: np.ndarray, sample_rate_hz: float,
                    meta: Mapping[str, Any] | None = None) -> Path:
    """Write a whole recording at once."""
    with RecordingWriter(csv_path, columns, sample_rate_hz, meta) as w:
        w.write_rows(data)
    return Path(csv_path)


def standard_columns(prefixes: Iterable[str] = ("u", "y")) -> list[str]:
    """``t`` then prefix1..prefix4 for each prefix, e.g. t,u1..u4,y1..y4."""
    return ["t"] + [f"{p}{i}" for p in prefixes for i in range(1, 5)]
