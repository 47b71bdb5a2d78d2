"""A recording session on disk: the segment files, the writer that fills them from the loop's
ring, and the reader that puts them back together.

The writer side (:class:`SegmentWriter`) runs in a thread or in a child process
(:func:`writer_process`) beside the loop: it drains the ring buffer the loop fills
(avis.runtime.recorder), opens a new segment at every marker the loop posts (a change of what
the sidecar says) or when a file exceeds the rotation size or length, and writes either the
interchange format (``csv``: avis.recording.RecordingWriter) or the HDF5 archive (``h5``:
avis.archive.ArchiveWriter, chunked and compressed, the sidecar's keys as attributes). Each sidecar carries ``segment``, ``start_tick`` and
``start_time_s`` (loop time of its first row), so :func:`read_session` and :func:`join_session`
can put the pieces back in order on the loop's time base.
"""
from __future__ import annotations

import collections
import logging
import os
import queue
import time
from pathlib import Path

import numpy as np

from avis.archive import ArchiveWriter

#: Permissions of the runtime's recording files: owner read/write, group read, nobody else.
RECORDING_MODE = 0o640
from avis.recording import Recording, RecordingWriter, read_recording

#: Recording file formats the recorder writes, by name -> file suffix.
FORMATS = {"csv": ".csv", "h5": ".h5"}
#: Length of an archive chunk the recorder writes [s of samples].
H5_CHUNK_S = 0.25


def session_columns(has_base: bool) -> list[str]:
    """Columns the runtime records: t, u1..u4, y1..y4, [b1..b4], e1..e4, then two extra columns
    (the format keeps extra columns): ``fault`` (1 while a fault is latched) and ``seq`` (the
    driver's frame sequence number, -1 when the row has no reading of its own: no frame arrived, or a
    stale one was held)."""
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
                 prefix: str, rotate_bytes: int, on_file, fmt: str = "csv", rotate_s: float | None = None) -> None:
        if fmt not in FORMATS:
            raise ValueError(f"recording format must be one of {', '.join(FORMATS)}, got {fmt!r}")
        self.fmt = fmt
        #: Rows after which a segment rotates (loop time, so a replayed run rotates at the same rows).
        self.rotate_rows = None if rotate_s is None else max(1, int(round(rotate_s * rate_hz)))
        self.ring, self.ctrl = ring, ctrl
        self.capacity = ring.shape[0]
        self.columns, self.rate_hz = columns, rate_hz
        self.directory, self.prefix, self.rotate_bytes = directory, prefix, rotate_bytes
        self.markers: collections.deque[tuple[int, dict]] = collections.deque()
        self.on_file = on_file
        self.writer: RecordingWriter | ArchiveWriter | None = None
        self.segment = -1
        self.seg_tick0 = 0
        self.seg_meta: dict = {}
        self.last_file: Path | None = None

    def _open(self, tick0: int, meta: dict, base: dict | None = None) -> None:
        """A new segment from ``tick0`` with sidecar ``meta``; ``base``: the meaning later
        rotations continue (``meta`` without its rotation note)."""
        self.close()
        self.segment += 1
        path = self.directory / f"{self.prefix}_{self.segment:03d}{FORMATS[self.fmt]}"
        full = dict(meta)
        full.update(segment=self.segment, start_tick=int(tick0), start_time_s=tick0 / self.rate_hz,
                    session=self.prefix)
        if self.fmt == "h5":
            # Chunks of 0.25 s, written whole (a chunk compressed again at every flush would be
            # stored anew each time): a killed writer loses its partial chunk and what came
            # since its last flush, under half a second, never a rewritten chunk's bloat.
            self.writer = ArchiveWriter(path, self.columns, self.rate_hz, full,
                                        chunk_samples=max(16, int(round(H5_CHUNK_S * self.rate_hz))), whole_chunks=True)
        else:
            self.writer = RecordingWriter(path, self.columns, self.rate_hz, full)
        # The owner and the group (the socket's, 0660) read a recording; the world does not.
        for p in (path, path.with_suffix(".yaml")):
            if p.exists():
                os.chmod(p, RECORDING_MODE)
        self.seg_tick0, self.seg_meta, self.last_file = tick0, meta if base is None else base, path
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
            tick0 = int(self.ring[tail % self.capacity, 0])
            if meta is not None or self.writer is None:
                rotated = meta is not None and meta.get("_rotated")
                meta = dict(self.seg_meta) if meta is None else meta
                base = dict(self.seg_meta) if rotated else None
                meta.pop("_rotated", None)
                self._open(tick0, meta, base)
            elif self.rotate_rows is not None and self.writer.rows_written >= self.rotate_rows:
                self._open(tick0, self._rotation_meta("time"), dict(self.seg_meta))
            end = min(head, self.markers[0][0]) if self.markers else head
            if self.rotate_rows is not None:
                assert self.writer is not None
                end = min(end, tail + self.rotate_rows - self.writer.rows_written)  # a file is rotate_s long
            if tail < end:
                # One write per drain (both halves of a wrapped ring together), flushed right
                # after: the file on disk ends on a complete line except during that one call.
                idx = np.arange(tail, end) % self.capacity
                block = self.ring[idx]
                block[:, 0] = (block[:, 0] - self.seg_tick0) / self.rate_hz
                assert self.writer is not None  # a segment is open while rows are pending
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
            meta = self._rotation_meta("size")
            meta["_rotated"] = True
            self.markers.appendleft((tail, meta))

    def _rotation_meta(self, why: str) -> dict:
        meta = dict(self.seg_meta)
        meta["notes"] = (str(meta.get("notes") or "") + f" (continued after {why} rotation)").strip()
        return meta


def writer_process(ring_path: str, shape: tuple[int, int], columns: list[str], rate_hz: float, directory: str,
                    prefix: str, flush_s: float, rotate_bytes: int, markers_q, status_q, parent_pid: int,
                    fmt: str = "csv", rotate_s: float | None = None) -> None:
    """Child-process writer: its CSV formatting or HDF5 compression never competes with the loop
    for the GIL."""
    mm = np.memmap(ring_path, dtype=np.float64, mode="r+", shape=(shape[0] * shape[1] + 8,))
    ring = mm[:shape[0] * shape[1]].reshape(shape)
    ctrl = mm[shape[0] * shape[1]:].view(np.int64)
    w = SegmentWriter(ring, ctrl, columns, rate_hz, Path(directory), prefix, rotate_bytes,
                       on_file=lambda path: status_q.put(("file", str(path))), fmt=fmt, rotate_s=rotate_s)
    if fmt == "h5":
        import h5py  # noqa: F401  (the first file's open must not wait for the import on a busy machine)
    # Imports done, the ring mapped: the recorder reports the recording started only after this.
    status_q.put(("ready", os.getpid()))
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
        except Exception as exc:  # a full disk fails the last flush too: said once, no traceback
            status_q.put(("error", f"{type(exc).__name__}: {exc} (closing the file)"))
        finally:
            status_q.put(("done", None))
            try:
                os.unlink(ring_path)
            except OSError:
                pass


def repair_dead_archives(directory: str | Path) -> list[tuple[Path, int]]:
    """Archives in ``directory`` left open by a writer process that no longer exists (kill -9,
    power loss of the writer alone), rewritten as closed files (avis.archive.repair), so that
    any HDF5 reader opens them, not only SWMR readers. A file whose writer is alive is left
    alone. Returns ``(path, samples kept)`` per repaired file."""
    import h5py

    from avis.archive import needs_repair, repair

    done = []
    for path in sorted(Path(directory).glob("*.h5")):
        if not needs_repair(path):
            continue
        try:
            with h5py.File(path, "r", libver="latest", swmr=True) as f:
                pid = int(f.attrs.get("writer_pid", -1))
        except (OSError, ValueError):
            continue  # not an archive we can read: the readers will say why
        if pid <= 0 or _alive(pid):
            continue  # not written by an avis recorder, or its writer still runs
        try:
            done.append((path, repair(path)))
        except (OSError, ValueError) as exc:  # (ArchiveError is a ValueError): leave it to the readers
            logging.getLogger("avis.recorder").warning("%s: cannot repair: %s", path, exc)
    return done


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def session_files(directory: str | Path, prefix: str | None = None) -> list[Path]:
    """Segment files (CSV or archive) of a session in order (the newest session when ``prefix``
    is None)."""
    directory = Path(directory)
    files = [f for suffix in FORMATS.values() for f in directory.glob(f"*_[0-9][0-9][0-9]*{suffix}")
             if f.stem.rsplit("_", 1)[-1].isdigit()]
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
