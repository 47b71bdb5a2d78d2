"""The scope's windows: the recent decimated traces the web process keeps (:class:`TraceRing`,
sent first to a page that connects) and a bounded window of the running archive's rows, read
back for the page (:func:`read_window`).

``avis run --record DIR`` writes the archive as segments ``PREFIX_000.csv`` (or ``.h5``),
``PREFIX_001...`` (avis.runtime.session); each segment's time column starts at 0 and its
sidecar (or the archive's attributes) says ``start_time_s``, the loop time of its first row, so
loop time = ``start_time_s + t`` across segments. :func:`read_window` reads the newest
``seconds`` of them, newest segments first, and thins the rows to at most ``max_points``
samples by block means (a boxcar before the decimation, so no aliasing; the fault flag by the
block's maximum, so a one-tick fault is not averaged away).

Bounded on every side, because the page asks for it over HTTP: at most :data:`MAX_SECONDS` of
loop time, :data:`MAX_POINTS` samples, :data:`MAX_CSV_BYTES` of CSV text per request (the
interchange format is text: ~150 bytes a row, so at 2 kHz ~100 s; the newest rows are read and
the answer says it was cut), HDF5 segments read in blocks. A CSV segment being written ends on
a partial line at most during one write: that line is left out.
"""
from __future__ import annotations

import glob
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avis.recording import RecordingError, read_header

MAX_SECONDS = 600.0
MAX_POINTS = 5000
MAX_CSV_BYTES = 32 << 20
_H5_BLOCK_ROWS = 1 << 16
#: The signal groups of a trace message: name -> recording columns.
GROUP_COLUMNS = {g: [f"{g}{i}" for i in range(1, 5)] for g in ("y", "u", "b", "e")}


class HistoryError(ValueError):
    """The archive cannot be read back; the message names the file or what is missing."""


@dataclass(frozen=True)
class ArchiveSource:
    """Where the running archive is: its folder, session prefix and format (``csv``/``h5``)."""

    directory: str
    prefix: str
    fmt: str

    @classmethod
    def from_status(cls, recording: dict | None) -> "ArchiveSource":
        """The archive of a daemon's ``status["recording"]`` (the archive's entry when an
        ad-hoc recording runs beside it, else the one recording).

        Raises
        ------
        HistoryError
            When nothing is being recorded.
        """
        if not recording:
            raise HistoryError("the daemon is not recording: start it with --record DIR for a history")
        chosen = recording
        for member in recording.get("recorders") or ():
            if member.get("role") == "archive":
                chosen = member
        try:
            return cls(str(chosen["directory"]), str(chosen["prefix"]), str(chosen.get("format") or "csv"))
        except KeyError as exc:
            raise HistoryError(f"the daemon's recording status has no {exc.args[0]!r}") from None

    def segments(self) -> list[Path]:
        """The session's segment files, oldest first."""
        pattern = os.path.join(glob.escape(self.directory), glob.escape(self.prefix) + "_[0-9][0-9][0-9]*." + self.fmt)
        return sorted(Path(p) for p in glob.glob(pattern))


def _csv_tail(path: Path, columns: tuple[str, ...], rows: int, budget: int) -> tuple[np.ndarray, bool]:
    """The last ``rows`` complete rows of a CSV segment (fewer when ``budget`` bytes do not hold
    them: then ``cut`` is True), shape (m, len(columns))."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        header = len(fh.readline())
        probe = min(size - header, 1 << 16)
        fh.seek(size - probe)
        sample = fh.read(probe)
        per_row = probe / max(1, sample.count(b"\n"))
        want = int(per_row * (rows + 2)) + 1
        cut = want > budget
        take = min(size - header, want, budget)
        fh.seek(size - take)
        raw = fh.read(take)
    end = raw.rfind(b"\n") + 1  # a line being written has no newline yet
    start = raw.find(b"\n") + 1 if take < size - header else 0  # the first line may be cut
    text = raw[start:end]
    if not text.strip():
        return np.empty((0, len(columns))), cut
    with warnings.catch_warnings():  # a bad value ends numpy's C parser early: the count says so below
        warnings.simplefilter("ignore", DeprecationWarning)
        values = np.fromstring(text.replace(b"\n", b",").decode("ascii", "replace"), sep=",")
    if values.size % len(columns):
        raise HistoryError(f"{path}: rows of other than {len(columns)} values near the end of the file")
    block = values.reshape(-1, len(columns))
    return block[-rows:], cut


def _reduce(block: np.ndarray, step: int, fault_col: int | None) -> np.ndarray:
    """Block means of ``step`` rows (the fault column: the block's maximum)."""
    n = block.shape[0] // step * step
    if n == 0:
        return block[:0]
    shaped = block[block.shape[0] - n:].reshape(-1, step, block.shape[1])
    out = shaped.mean(axis=1)
    if fault_col is not None:
        out[:, fault_col] = shaped[:, :, fault_col].max(axis=1)
    return out


def _rate(path: Path, fmt: str) -> float:
    try:
        if fmt == "h5":
            from avis.archive import read_archive_header

            return float(read_archive_header(path)[1]["sample_rate_hz"])
        return float(read_header(path)[1]["sample_rate_hz"])
    except (RecordingError, OSError) as exc:
        raise HistoryError(f"{path}: cannot be read back: {exc}") from None


def _segment_rows(path: Path, fmt: str, rows: int, budget: int) -> tuple[tuple[str, ...], float, float, np.ndarray, bool]:
    """(columns, rate, start_time_s, last ``rows`` rows, cut) of one segment."""
    try:
        if fmt == "h5":
            from avis.archive import _open, read_archive_header

            columns, meta, n = read_archive_header(path)
            first = max(0, n - rows)
            with _open(path) as f:
                sig = f["signals"]
                parts = [np.column_stack([sig[c][s:min(n, s + _H5_BLOCK_ROWS)] for c in columns])
                         for s in range(first, n, _H5_BLOCK_ROWS)]
            block = np.vstack(parts) if parts else np.empty((0, len(columns)))
            cut = False
        else:
            columns, meta = read_header(path)
            block, cut = _csv_tail(path, columns, rows, budget)
    except (RecordingError, OSError) as exc:
        raise HistoryError(f"{path}: cannot be read back: {exc}") from None
    return columns, float(meta["sample_rate_hz"]), float(meta.get("start_time_s") or 0.0), block, cut


def read_window(source: ArchiveSource, seconds: float, max_points: int = 2000,
                gmap: np.ndarray | None = None) -> dict[str, Any]:
    """The newest ``seconds`` of the archive, thinned to at most ``max_points`` samples.

    Parameters
    ----------
    source : ArchiveSource
    seconds : float
        Window length [s of loop time], clipped to (0, :data:`MAX_SECONDS`].
    max_points : int
        Samples wanted at most, clipped to [10, :data:`MAX_POINTS`].
    gmap : ndarray, shape (4, 4), optional
        y -> [heave, tilt_x, tilt_y, twist] (web_analysis.generalized_map): adds ``g``.

    Returns
    -------
    dict
        ``t`` [s of loop time], ``y``, ``u``, ``b``, ``e`` (four lists each; ``b`` zeros when
        the archive has no floor sensors), ``g`` (with ``gmap``), ``fault``, and ``files``,
        ``rate_hz``, ``step`` (rows per sample), ``seconds`` (covered), ``cut`` (the byte
        bound left older rows out).

    Raises
    ------
    HistoryError
        No segment, or one that cannot be read.
    """
    if not np.isfinite(seconds) or seconds <= 0:
        raise HistoryError(f"seconds must be a positive number, got {seconds!r}")
    seconds = min(float(seconds), MAX_SECONDS)
    max_points = int(min(max(max_points, 10), MAX_POINTS))
    segments = source.segments()
    if not segments:
        raise HistoryError(f"no segment {source.prefix}_NNN.{source.fmt} in {source.directory} yet")
    picked: list[tuple[Path, tuple[str, ...], float, np.ndarray]] = []
    budget, cut, rate = MAX_CSV_BYTES, False, None
    need = 0
    for path in reversed(segments):
        if rate is None:
            rate = _rate(path, source.fmt)
            need = int(round(seconds * rate))
        columns, _, t0, block, cut_here = _segment_rows(path, source.fmt, need, budget)
        if block.shape[0]:
            picked.append((path, columns, t0, block))
        budget -= block.nbytes // 4  # ~4 text bytes per stored byte: one CSV budget across segments
        need -= block.shape[0]
        cut = cut or cut_here
        if need <= 0 or cut or budget <= 0:
            break
    assert rate is not None
    total = sum(p[3].shape[0] for p in picked)
    step = max(1, -(-total // max_points))
    names = ["t", *[c for g in GROUP_COLUMNS.values() for c in g], "fault"]
    out_blocks = []
    for path, columns, t0, block in reversed(picked):
        idx = {c: i for i, c in enumerate(columns)}
        full = np.zeros((block.shape[0], len(names)))
        for j, c in enumerate(names):
            if c in idx:
                full[:, j] = block[:, idx[c]]
        full[:, 0] += t0
        out_blocks.append(_reduce(full, step, len(names) - 1))
    rows = np.vstack(out_blocks) if out_blocks else np.empty((0, len(names)))
    out: dict[str, Any] = {"t": rows[:, 0].tolist()}
    for k, g in enumerate(GROUP_COLUMNS):
        out[g] = rows[:, 1 + 4 * k:5 + 4 * k].T.tolist()
    if gmap is not None:
        out["g"] = (rows[:, 1:5] @ gmap.T).T.tolist()
    out["fault"] = (rows[:, -1] != 0).astype(int).tolist()
    out.update(files=[str(p[0]) for p in reversed(picked)], rate_hz=rate, step=step,
               seconds=total / rate, cut=bool(cut))
    return out


RECENT_S = 300.0  # the scope's longest live time base: 5 min of decimated traces in the web process
BACKLOG_POINTS = 6000  # a longer backlog is thinned to this many samples (JSON a page parses at once)
TRACE_GROUPS = ("y", "u", "b", "e", "g")


class TraceRing:
    """The last ``seconds`` of decimated trace messages as one array (t, y, u, b, e, g, fault).

    Parameters
    ----------
    rate_hz : float
        Samples per second of the decimated traces.
    seconds : float
    """

    WIDTH = 1 + 4 * len(TRACE_GROUPS) + 1

    def __init__(self, rate_hz: float, seconds: float = RECENT_S) -> None:
        self._a = np.zeros((max(16, int(rate_hz * seconds)), self.WIDTH))
        self._n = 0

    def add(self, msg: dict) -> None:
        """Append a :class:`TraceDecimator` message (``g`` zeros until the geometry is known)."""
        k = len(msg["t"])
        if not k:
            return
        block = np.zeros((k, self.WIDTH))
        block[:, 0] = msg["t"]
        for j, g in enumerate(TRACE_GROUPS):
            if g in msg:
                block[:, 1 + 4 * j:5 + 4 * j] = np.asarray(msg[g]).T
        block[:, -1] = msg["fault"]
        cap = self._a.shape[0]
        if self._n and block[0, 0] < self._a[(self._n - 1) % cap, 0]:
            self._n = 0  # the loop's time went back (a new daemon run): the old traces are another run
        idx = (self._n + np.arange(k)) % cap
        self._a[idx] = block
        self._n += k

    def window(self, seconds: float, max_points: int = BACKLOG_POINTS) -> dict:
        """The last ``seconds`` as one message, thinned by stride to at most ``max_points``."""
        cap = self._a.shape[0]
        rows = self._a[:self._n] if self._n <= cap else np.roll(self._a, -(self._n % cap), axis=0)
        if rows.shape[0]:
            rows = rows[rows[:, 0] >= rows[-1, 0] - seconds]
        step = max(1, -(-rows.shape[0] // max(1, max_points)))
        rows = rows[::-1][::step][::-1]  # the newest sample always kept
        out: dict[str, Any] = {"t": rows[:, 0].tolist(), "backlog": True, "step": step}
        for j, g in enumerate(TRACE_GROUPS):
            out[g] = rows[:, 1 + 4 * j:5 + 4 * j].T.tolist()
        out["fault"] = rows[:, -1].astype(int).tolist()
        return out
