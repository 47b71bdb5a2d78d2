"""A recording session on disk: the segment files, the writer that fills them from the loop's
ring, and the reader that puts them back together.

The writer side (:class:`SegmentWriter`) runs in a thread or in a child process
(:func:`writer_process`) beside the loop: it drains the ring buffer the loop fills
(avis.runtime.recorder), opens a new segment at every marker the loop posts (a change of what
the sidecar says) or when a file exceeds the rotation size, and writes the interchange format
through avis.recording.RecordingWriter. Each sidecar carries ``segment``, ``start_tick`` and
``start_time_s`` (loop time of its first row), so :func:`read_session` and :func:`join_session`
can put the pieces back in order on the loop's time base.
"""
from __future__ import annotations

import collections
import os
import queue
import time
from pathlib import Path

import numpy as np

from avis.recording import Recording, RecordingWriter, read_recording


def session_columns(has_base: bool) -> list[str]:
    """Columns the runtime records: t, u1..u4, y1..y4, [b1..b4], e1..e4, then two extra columns
    (the format keeps extra columns): ``fault`` (1 while a fault is latched) and ``seq`` (the
    driver's frame sequence number, -1 when no frame arrived)."""
    cols = ["t"] + [f"u{i}" for i in range(1, 5)] + [f"y{i}" for i in range(1, 5)]
    if has_base:
        cols += [f"b{i}" for i in range(1, 5)]
    return cols + [f"e{i}" for i in range(1, 5)] + ["fault", "seq"]


#: Slots of the shared control array (int64) after the ring: the loop advances HEAD, the writer
#: TAIL and ROWS (rows written); STOP asks the writer to finish.
HEAD, TAIL, STOP, ROWS = 0, 1, 2, 3


class SegmentWriter:
    """The writer side: drains the ring into segment files (in a thread or a child process)."""

    def __init__(self, ring: np.ndarray, ctrl: np.ndarray, columns: list[str], rate_hz: float, directory: Path,
                 prefix: str, rotate_bytes: int, on_file) -> None:
        self.ring, self.ctrl = ring, ctrl
        self.capacity = ring.shape[0]
        self.columns, self.rate_hz = columns, rate_hz
        self.directory, self.prefix, self.rotate_bytes = directory, prefix, rotate_bytes
        self.markers: collections.deque[tuple[int, dict]] = collections.deque()
        self.on_file = on_file
        self.writer: RecordingWriter | None = None
        self.segment = -1
        self.seg_tick0 = 0
        self.seg_meta: dict = {}
        self.last_file: Path | None = None

    def _open(self, tick0: int, meta: dict) -> None:
        self.close()
        self.segment += 1
        path = self.directory / f"{self.prefix}_{self.segment:03d}.csv"
        full = dict(meta)
        full.update(segment=self.segment, start_tick=int(tick0), start_time_s=tick0 / self.rate_hz,
                    session=self.prefix)
        self.writer = RecordingWriter(path, self.columns, self.rate_hz, full)
        self.seg_tick0, self.seg_meta, self.last_file = tick0, meta, path
        self.on_file(path)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    def drain(self) -> None:
        ctrl = self.ctrl
        head = int(ctrl[HEAD])
        tail = int(ctrl[TAIL])
        while tail < head:
            # Rows up to the next marker belong to the current segment.
            meta = None
            while self.markers and self.markers[0][0] <= tail:
                _, meta = self.markers.popleft()  # several at one row: the last one holds
            if meta is not None or self.writer is None:
                self._open(int(self.ring[tail % self.capacity, 0]), meta if meta is not None else dict(self.seg_meta))
            end = min(head, self.markers[0][0]) if self.markers else head
            if tail < end:
                # One write per drain (both halves of a wrapped ring together), flushed right
                # after: the file on disk ends on a complete line except during that one call.
                idx = np.arange(tail, end) % self.capacity
                block = self.ring[idx]
                block[:, 0] = (block[:, 0] - self.seg_tick0) / self.rate_hz
                self.writer.write_rows(block)
                ctrl[ROWS] += end - tail
                tail = end
                ctrl[TAIL] = tail

    def flush_and_rotate(self) -> None:
        if self.writer is None:
            return
        self.writer.flush()
        tail = int(self.ctrl[TAIL])
        try:
            size = self.last_file.stat().st_size if self.last_file else 0
        except OSError:
            size = 0
        if self.writer.rows_written and size > self.rotate_bytes and not (self.markers and self.markers[0][0] <= tail):
            # Rotation by size: the next row opens a new file with the same meaning.
            meta = dict(self.seg_meta)
            meta["notes"] = (str(meta.get("notes") or "") + " (continued after size rotation)").strip()
            self.markers.appendleft((tail, meta))


def writer_process(ring_path: str, shape: tuple[int, int], columns: list[str], rate_hz: float, directory: str,
                    prefix: str, flush_s: float, rotate_bytes: int, markers_q, status_q, parent_pid: int) -> None:
    """Child-process writer: its CSV formatting never competes with the loop for the GIL."""
    mm = np.memmap(ring_path, dtype=np.float64, mode="r+", shape=(shape[0] * shape[1] + 8,))
    ring = mm[:shape[0] * shape[1]].reshape(shape)
    ctrl = mm[shape[0] * shape[1]:].view(np.int64)
    w = SegmentWriter(ring, ctrl, columns, rate_hz, Path(directory), prefix, rotate_bytes,
                       on_file=lambda path: status_q.put(("file", str(path))))
    try:
        while True:
            stop = bool(ctrl[STOP]) or os.getppid() != parent_pid  # the daemon died: save what is there
            deadline = time.monotonic() + flush_s / 2
            while True:
                try:
                    item = markers_q.get(timeout=max(0.0, deadline - time.monotonic()))
                except queue.Empty:
                    break
                except (EOFError, OSError):
                    stop = True
                    break
                if item is None:  # a wake-up: the loop is filling the ring faster than we drain
                    break
                w.markers.append(item)
            w.drain()
            w.flush_and_rotate()
            if stop:
                break
    except Exception as exc:
        status_q.put(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        try:
            w.close()
        finally:
            status_q.put(("done", None))
            try:
                os.unlink(ring_path)
            except OSError:
                pass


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
