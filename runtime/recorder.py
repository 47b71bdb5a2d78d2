"""Recording from the loop: a ring buffer filled by the loop, drained to disk by a writer thread.

The loop's only cost is copying one row into a preallocated ring (no I/O, no lock, never
blocks); a writer thread drains the ring into files of the interchange format
(shared/docs/recording-format.md, via avis.tools.recording.RecordingWriter) and flushes at least
every ``flush_s`` (<= 0.5 s), so a crash loses at most that much. When the disk is too slow and
the ring is full, rows are dropped and counted, and the next row starts a new file (the format
needs uniform time, so a gap is never written into one file).

A recording session is a sequence of *segments*, ``PREFIX_000.csv``, ``PREFIX_001.csv``, ...: a
new segment begins whenever what the sidecar says changes (mode, controller, payload,
excitation, a fault) and when a file exceeds the rotation size, so each file's ``NAME.yaml`` is
true for every row of it. Each sidecar carries ``start_tick`` and ``start_time_s`` (loop time
of its first row) and ``segment``, so :func:`read_session` can put the pieces back in order.
"""
from __future__ import annotations

import collections
import threading
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from avis.tools.recording import Recording, RecordingWriter, read_recording

N = 4


def session_columns(has_base: bool) -> list[str]:
    """Columns the runtime records: t, u1..u4, y1..y4, [b1..b4], e1..e4, then two extra columns
    (the format keeps extra columns): ``fault`` (1 while a fault is latched) and ``seq`` (the
    driver's frame sequence number, -1 when no frame arrived)."""
    cols = ["t"] + [f"u{i}" for i in range(1, 5)] + [f"y{i}" for i in range(1, 5)]
    if has_base:
        cols += [f"b{i}" for i in range(1, 5)]
    return cols + [f"e{i}" for i in range(1, 5)] + ["fault", "seq"]


class Recorder:
    """Ring buffer + writer thread writing a session of recording segments.

    Parameters
    ----------
    directory : str or Path
        Where the files go (created).
    rate_hz : float
        Loop rate = sample rate [Hz].
    has_base : bool
        Record b1..b4 (the driver has floor sensors).
    meta : mapping
        Sidecar keys of the first segment (mode, controller, payload, excitation, notes).
    prefix : str
        File name stem; segments are ``PREFIX_NNN.csv``.
    flush_s : float
        Longest time between flushes [s].
    rotate_bytes : int
        Start a new segment when a file grows beyond this.
    buffer_s : float
        Ring capacity [s of samples].
    start : bool
        Start the writer thread now (False: call :meth:`start`; tests of a full ring).
    """

    def __init__(self, directory: str | Path, rate_hz: float, has_base: bool, meta: Mapping[str, Any],
                 prefix: str | None = None, flush_s: float = 0.25, rotate_bytes: int = 64 << 20,
                 buffer_s: float = 4.0, start: bool = True) -> None:
        if not 0 < flush_s <= 0.5:
            raise ValueError(f"flush_s must be in (0, 0.5] s, got {flush_s}")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix or time.strftime("avis_%Y%m%dT%H%M%S")
        self.rate_hz = float(rate_hz)
        self.columns = session_columns(has_base)
        self.has_base = has_base
        self.flush_s = float(flush_s)
        self.rotate_bytes = int(rotate_bytes)
        self.capacity = max(64, int(buffer_s * rate_hz))
        self._ring = np.zeros((self.capacity, len(self.columns)))
        self._head = 0  # rows pushed (loop thread only writes it)
        self._tail = 0  # rows written (writer thread only writes it)
        self._markers: collections.deque[tuple[int, dict]] = collections.deque()
        self._meta = dict(meta)
        self._markers.append((0, dict(meta)))
        self.dropped_rows = 0
        self._dropping = 0
        self.files: list[Path] = []
        self.rows_written = 0
        self.error: str | None = None
        self._writer: RecordingWriter | None = None
        self._seg_tick0 = 0
        self._segment = -1
        self._stop = threading.Event()
        self._wake = threading.Event()
        # column slices for push()
        self._iu = slice(1, 5)
        self._iy = slice(5, 9)
        self._ib = slice(9, 13) if has_base else None
        self._ie = slice(13, 17) if has_base else slice(9, 13)
        self._ifault = len(self.columns) - 2
        self._thread = threading.Thread(target=self._run, name="avis-recorder", daemon=True)
        if start:
            self._thread.start()

    def start(self) -> None:
        """Start the writer thread (when constructed with ``start=False``)."""
        if not self._thread.is_alive():
            self._thread.start()

    # loop side -------------------------------------------------------------------------
    def push(self, tick: int, u: np.ndarray, y: np.ndarray, b: np.ndarray | None, e: np.ndarray,
             fault: float, seq: int = -1) -> None:
        """Append one row (loop thread). Never blocks: a full ring drops the row and counts it."""
        head = self._head
        if head - self._tail >= self.capacity:
            self.dropped_rows += 1
            self._dropping += 1
            return
        if self._dropping:
            meta = dict(self._meta)
            meta["notes"] = f"{meta.get('notes') or ''} (recorder ring overflowed: {self._dropping} rows dropped " \
                            f"before this segment)".strip()
            self._markers.append((head, meta))
            self._dropping = 0
        row = self._ring[head % self.capacity]
        row[0] = tick
        row[self._iu] = u
        row[self._iy] = y
        if self._ib is not None:
            if b is None:
                row[self._ib] = 0.0
            else:
                row[self._ib] = b
        row[self._ie] = e
        row[self._ifault] = fault
        row[self._ifault + 1] = seq
        self._head = head + 1

    def new_segment(self, meta: Mapping[str, Any]) -> None:
        """From the next pushed row on, write a new file with this sidecar (loop thread, rare)."""
        self._meta = dict(meta)
        self._markers.append((self._head, self._meta))
        self._wake.set()

    @property
    def pending_rows(self) -> int:
        return self._head - self._tail

    # writer side -----------------------------------------------------------------------
    def _open(self, tick0: int, meta: dict) -> None:
        self._close_writer()
        self._segment += 1
        path = self.directory / f"{self.prefix}_{self._segment:03d}.csv"
        full = dict(meta)
        full.update(segment=self._segment, start_tick=int(tick0), start_time_s=tick0 / self.rate_hz,
                    session=self.prefix)
        self._writer = RecordingWriter(path, self.columns, self.rate_hz, full)
        self._seg_tick0 = tick0
        self._seg_meta = meta
        self.files.append(path)

    def _close_writer(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def _drain(self) -> None:
        head = self._head
        while self._tail < head:
            tail = self._tail
            # Rows up to the next marker belong to the current segment.
            end = head
            meta = None
            while self._markers and self._markers[0][0] <= tail:
                _, meta = self._markers.popleft()  # several at one row: the last one holds
            if meta is not None:
                self._open(int(self._ring[tail % self.capacity, 0]), meta)
            if self._markers:
                end = min(end, self._markers[0][0])
            if self._writer is None:  # pragma: no cover - first marker is at row 0
                self._open(int(self._ring[tail % self.capacity, 0]), dict(self._meta))
            if tail < end:
                # One write per drain (both halves of a wrapped ring together), flushed right
                # after: the file on disk ends on a complete line except during that one call.
                idx = np.arange(tail, end) % self.capacity
                block = self._ring[idx]
                block[:, 0] = (block[:, 0] - self._seg_tick0) / self.rate_hz
                self._writer.write_rows(block)
                self.rows_written += end - tail
                self._tail = end

    def _fh_size(self) -> int:
        try:
            return self.files[-1].stat().st_size
        except OSError:
            return 0

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._wake.wait(self.flush_s / 2)
                self._wake.clear()
                self._drain()
                if self._writer is not None:
                    self._writer.flush()
                    if self._writer.rows_written and self._fh_size() > self.rotate_bytes and \
                            not (self._markers and self._markers[0][0] <= self._tail):
                        # Rotation by size: the next row opens a new file with the same meaning.
                        meta = dict(self._seg_meta)
                        meta["notes"] = (str(meta.get("notes") or "") + " (continued after size rotation)").strip()
                        self._markers.appendleft((self._tail, meta))
            self._drain()
        except Exception as exc:  # a dead disk must never take the loop down; say so in status
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            try:
                self._close_writer()
            except Exception as exc:  # pragma: no cover
                self.error = self.error or f"{type(exc).__name__}: {exc}"

    def close(self, timeout_s: float = 10.0) -> None:
        """Write everything pushed so far, close the files, stop the thread (not the loop thread)."""
        self._stop.set()
        self._wake.set()
        if not self._thread.is_alive() and self._thread.ident is None:
            self._thread.start()  # never started: drain once and close
        self._thread.join(timeout_s)

    def status(self) -> dict:
        return {"directory": str(self.directory), "prefix": self.prefix,
                "files": [str(p) for p in self.files[-3:]], "segments": len(self.files),
                "rows_written": self.rows_written, "pending_rows": self.pending_rows,
                "dropped_rows": self.dropped_rows, "error": self.error}


def session_files(directory: str | Path, prefix: str | None = None) -> list[Path]:
    """Segment CSVs of a session in order (the newest session when ``prefix`` is None)."""
    directory = Path(directory)
    files = [f for f in directory.glob("*_[0-9][0-9][0-9]*.csv") if f.stem.rsplit("_", 1)[-1].isdigit()]
    files.sort(key=lambda f: (f.stem.rsplit("_", 1)[0], int(f.stem.rsplit("_", 1)[1])))
    if prefix is None and files:
        prefix = max(f.stem.rsplit("_", 1)[0] for f in files)
    return [f for f in files if f.stem.rsplit("_", 1)[0] == prefix]


def read_session(directory: str | Path, prefix: str | None = None) -> list[Recording]:
    """Read and validate every segment of a session, in order."""
    return [read_recording(f) for f in session_files(directory, prefix)]


def join_session(recordings: list[Recording]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Concatenate segments on the loop's time base.

    Returns
    -------
    t_s : ndarray
        Loop time of every row [s] (start_time_s of its segment + t).
    columns : dict
        Column name -> concatenated values.
    """
    if not recordings:
        raise ValueError("no recording segments")
    t = np.concatenate([r.meta.get("start_time_s", 0.0) + r.t for r in recordings])
    names = recordings[0].columns
    cols = {n: np.concatenate([r.column(n) for r in recordings]) for n in names}
    return t, cols
