"""Recording from the loop: a ring buffer filled by the loop, drained to disk by a writer thread.

The loop's only cost is copying one row into a preallocated ring (no I/O, no lock, never
blocks); a writer thread drains the ring into files of the interchange format
(shared/docs/recording-format.md, via avis.recording.RecordingWriter) or of the HDF5 archive
(``fmt="h5"``, avis.archive) and flushes at least every ``flush_s`` (<= 0.5 s), so a crash
loses at most that much. When the disk is too slow and
the ring is full, rows are dropped and counted, and the next row starts a new file (the format
needs uniform time, so a gap is never written into one file).

A recording session is a sequence of *segments*, ``PREFIX_000.csv``, ``PREFIX_001.csv``, ...: a
new segment begins whenever what the sidecar says changes (mode, controller, payload,
excitation, a fault) and when a file exceeds the rotation size, so each file's ``NAME.yaml`` is
true for every row of it. The writer side and the session reader are in avis.runtime.session.
"""
from __future__ import annotations

import multiprocessing
import os
import queue
import tempfile
import threading
import logging
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from avis import kernels
from avis.runtime.session import FORMATS, HEAD, ROWS, STOP, TAIL, SegmentWriter, session_columns, writer_process

log = logging.getLogger("avis.recorder")



class Recorder:
    """Ring buffer filled by the loop, drained to a session of recording segments.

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
    rotate_s : float, optional
        Also start a new segment when a file holds this many seconds of samples (loop time).
    fmt : str
        ``csv`` (the interchange format, default) or ``h5`` (the HDF5 archive: chunked,
        shuffle + deflate compressed datasets, the sidecar's keys as attributes).
    buffer_s : float
        Ring capacity [s of samples].
    start : bool
        Start the writer now (False: call :meth:`start`; tests of a full ring).
    writer : str
        ``thread`` (default) or ``process``. The daemon uses a child process: formatting CSV
        is CPU work under the GIL, and in a thread it delays the loop thread (measured p99
        lateness 224 us with a writer thread, under 1 us without, at 2 kHz on the 2-core VM).
        The ring then lives in a memory-mapped file in /dev/shm shared with the child.
    """

    def __init__(self, directory: str | Path, rate_hz: float, has_base: bool, meta: Mapping[str, Any],
                 prefix: str | None = None, flush_s: float = 0.25, rotate_bytes: int = 64 << 20,
                 buffer_s: float = 60.0, start: bool = True, writer: str = "thread", fmt: str = "csv",
                 rotate_s: float | None = None) -> None:
        if not 0 < flush_s <= 0.5:
            raise ValueError(f"flush_s must be in (0, 0.5] s, got {flush_s}")
        if fmt not in FORMATS:
            raise ValueError(f"recording format must be one of {', '.join(FORMATS)}, got {fmt!r}")
        if rotate_s is not None and not rotate_s > 0:
            raise ValueError(f"rotate_s must be > 0 s, got {rotate_s}")
        self.fmt = fmt
        self.rotate_s = rotate_s
        if writer not in ("thread", "process"):
            raise ValueError(f"writer must be thread or process, got {writer!r}")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix or time.strftime("avis_%Y%m%dT%H%M%S")
        self.rate_hz = float(rate_hz)
        self.columns = session_columns(has_base)
        self.has_base = has_base
        self.flush_s = float(flush_s)
        self.rotate_bytes = int(rotate_bytes)
        self.capacity = max(64, int(buffer_s * rate_hz))
        self.mode = writer
        shape = (self.capacity, len(self.columns))
        if writer == "process":
            shm_dir = Path("/dev/shm") if Path("/dev/shm").is_dir() else Path(tempfile.gettempdir())
            self._ring_path: str | None
            fd, self._ring_path = tempfile.mkstemp(prefix="avis-ring-", dir=shm_dir)
            os.close(fd)
            mm = np.memmap(self._ring_path, dtype=np.float64, mode="w+", shape=(shape[0] * shape[1] + 8,))
            # Plain ndarray views of the map: np.memmap's Python-level __getitem__ costs ~0.3 us
            # on every push (the views keep the map alive through their base).
            self._ring = mm[:shape[0] * shape[1]].reshape(shape).view(np.ndarray)
            self._ctrl = mm[shape[0] * shape[1]:].view(np.int64).view(np.ndarray)
        else:
            self._ring_path = None
            self._ring = np.zeros(shape)
            self._ctrl = np.zeros(4, dtype=np.int64)
        self._ctrl[:] = 0
        self._half = self.capacity // 2
        self._head = 0  # rows pushed (loop side; mirrored into the control array)
        self._meta = dict(meta)
        self.dropped_rows = 0
        self._dropping = 0
        self.lossless = False
        self.files: list[Path] = []
        self.error: str | None = None
        self._reported_death = False
        self._done = False
        self._queues_closed = False
        # column slices for push()
        self._iu = slice(1, 5)
        self._iy = slice(5, 9)
        self._ib = slice(9, 13) if has_base else None
        self._ie = slice(13, 17) if has_base else slice(9, 13)
        self._ifault = len(self.columns) - 2
        # The compiled row copy (avis.kernels): one call instead of seven slice assignments.
        self._kern = None if kernels.compiled is None else kernels.compiled.rec_new(
            self._ring, len(self.columns), self._iu.start, self._iy.start, -1 if self._ib is None else self._ib.start,
            self._ie.start, self._ifault)
        self._kern_row: Callable[..., None] | None = None if kernels.compiled is None else kernels.compiled.rec_row
        if writer == "process":
            ctx = multiprocessing.get_context("spawn")  # never fork a threaded daemon
            self._markers_q = ctx.Queue()
            self._status_q = ctx.Queue()
            self._proc: Any = ctx.Process(target=writer_process, name="avis-recorder", daemon=True,
                                     args=(self._ring_path, shape, self.columns, self.rate_hz, str(self.directory),
                                           self.prefix, self.flush_s, self.rotate_bytes, self._markers_q,
                                           self._status_q, os.getpid(), fmt, rotate_s))
            self._post_marker(0, dict(meta))
            self._thread: threading.Thread | None = None
        else:
            self._sw = SegmentWriter(self._ring, self._ctrl, self.columns, self.rate_hz, self.directory, self.prefix,
                                      self.rotate_bytes, on_file=self.files.append, fmt=fmt, rotate_s=rotate_s)
            self._sw.markers.append((0, dict(meta)))
            self._stop = threading.Event()
            self._wake = threading.Event()
            self._thread = threading.Thread(target=self._run, name="avis-recorder", daemon=True)
            self._proc = None
        self._started = False
        #: The writer has started and done its imports (a thread writer: at once).
        self.ready = writer == "thread"
        #: Drop episodes: (first tick, last tick, rows) of each run of rows the full ring lost.
        self.drops: list[tuple[int, int, int]] = []
        self._drop_first = self._drop_last = -1
        if start:
            self.start()

    def start(self) -> None:
        """Start the writer (when constructed with ``start=False``)."""
        if self._started:
            return
        self._started = True
        if self._proc is not None:
            self._proc.start()
        else:
            assert self._thread is not None  # a thread writer has one
            self._thread.start()

    def wait_ready(self, timeout_s: float = 60.0) -> bool:
        """Wait until the writer runs with its imports done (a spawned process imports numpy and
        h5py, which a busy machine can take seconds for); True when it does.

        Parameters
        ----------
        timeout_s : float
            Longest wait [s].

        Returns
        -------
        bool
            False when the writer did not come up in time or died (:attr:`error` says why).
        """
        self.start()
        end = time.monotonic() + timeout_s
        while not self.ready:
            self._poll()
            if self.ready:
                break
            if self.error is not None or not self._writer_alive() or time.monotonic() > end:
                if self.error is None:
                    self.error = (f"the writer did not start within {timeout_s:g} s" if self._writer_alive()
                                  else "the writer process exited before it was ready")
                return False
            time.sleep(0.01)
        return True

    @property
    def rows_written(self) -> int:
        return int(self._ctrl[ROWS])

    def _post_marker(self, row: int, meta: dict) -> None:
        if self._proc is not None:
            self._markers_q.put((row, meta))
        else:
            self._sw.markers.append((row, meta))
            self._wake.set()

    def _kick(self) -> None:
        """Wake the writer now instead of at its next flush (lossless mode, ring half full)."""
        if self._proc is not None:
            if not self._queues_closed:
                self._markers_q.put(None)
        else:
            self._wake.set()

    def _wait_for_space(self, head: int, timeout_s: float = 30.0) -> bool:
        """Wait until the writer has freed a row (lossless mode); False if it never does."""
        end = time.monotonic() + timeout_s
        self._kick()
        while head - int(self._ctrl[TAIL]) >= self.capacity:
            if self.error is not None or time.monotonic() > end or not self._writer_alive():
                return False
            time.sleep(0.0002)
        return True

    def _writer_alive(self) -> bool:
        if self._proc is not None:
            return self._proc.is_alive()
        return self._thread is not None and self._thread.is_alive()

    # loop side -------------------------------------------------------------------------
    def push(self, tick: int, u: np.ndarray, y: np.ndarray, b: np.ndarray | None, e: np.ndarray,
             fault: float, seq: int = -1) -> None:
        """Append one row (loop thread).

        Real time: never blocks; a full ring drops the row and counts it. ``lossless`` (set by
        the loop when its clock is simulated, where waiting costs nothing): a full ring waits
        for the writer instead, so a lockstep run on a starved machine records every tick.
        """
        head = self._head
        pending = head - int(self._ctrl[TAIL])
        if pending >= self._half:
            if pending >= self.capacity:
                if not (self.lossless and self._wait_for_space(head)):
                    self.dropped_rows += 1
                    if not self._dropping:
                        self._drop_first = tick
                    self._drop_last = tick
                    self._dropping += 1
                    return
            elif pending == self._half and self.lossless:
                # A lockstep loop fills the ring in tens of milliseconds, far sooner than the
                # writer's flush period: wake it at half full so the loop never waits for it.
                self._kick()
        if self._dropping:
            self._end_drop_episode(head)
        slot = head % self.capacity
        copied = False
        if self._kern_row is not None:
            try:
                self._kern_row(self._kern, slot, tick, u, y, b, e, fault, seq)
                copied = True
            except (TypeError, ValueError):  # not float64 arrays of four: numpy converts below
                pass
        if not copied:
            row = self._ring[slot]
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
        self._ctrl[HEAD] = head + 1  # published after the row is complete

    def _end_drop_episode(self, head: int) -> None:
        """The ring has room again: a new segment whose sidecar names the lost ticks, and one log
        line (rare: once per episode, never per row)."""
        first, last, n = self._drop_first, self._drop_last, self._dropping
        self.drops.append((first, last, n))
        meta = dict(self._meta)
        meta["notes"] = f"{meta.get('notes') or ''} (recorder ring overflowed: {n} rows dropped before this " \
                        f"segment, ticks {first}..{last})".strip()
        self._post_marker(head, meta)
        self._dropping = 0
        log.warning("recording %s/%s: %d rows dropped, ticks %d..%d: the writer fell %.3g s behind (ring full; "
                    "runtime.record_buffer_s)", self.directory, self.prefix, n, first, last, self.capacity / self.rate_hz)

    def new_segment(self, meta: Mapping[str, Any]) -> None:
        """From the next pushed row on, write a new file with this sidecar (loop thread, rare)."""
        self._meta = dict(meta)
        self._post_marker(self._head, self._meta)

    @property
    def pending_rows(self) -> int:
        return self._head - int(self._ctrl[TAIL])

    # writer thread ---------------------------------------------------------------------
    def _run(self) -> None:
        sw = self._sw
        try:
            while not self._stop.is_set():
                self._wake.wait(self.flush_s / 2)
                self._wake.clear()
                sw.drain()
                sw.flush_and_rotate()
            sw.drain()
        except Exception as exc:  # a dead disk must never take the loop down; say so in status
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            try:
                sw.close()
            except Exception as exc:  # pragma: no cover
                self.error = self.error or f"{type(exc).__name__}: {exc}"

    def _poll(self) -> None:
        if self._proc is None or self._queues_closed:
            return
        while True:
            try:
                kind, value = self._status_q.get_nowait()
            except (queue.Empty, EOFError, OSError):
                return
            if kind == "ready":
                self.ready = True
            elif kind == "file":
                self.files.append(Path(value))
            elif kind == "error":
                self.error = value
            elif kind == "done":
                self._done = True

    def close(self, timeout_s: float = 10.0) -> None:
        """Write everything pushed so far, close the files, stop the writer (not the loop thread)."""
        if self._dropping:  # the recording ends inside a drop episode: it still counts, and is said
            first, last, n = self._drop_first, self._drop_last, self._dropping
            self.drops.append((first, last, n))
            self._dropping = 0
            log.warning("recording %s/%s: %d rows dropped, ticks %d..%d: the last ones before it closed (ring full; "
                        "runtime.record_buffer_s)", self.directory, self.prefix, n, first, last)
        self.start()  # never started: drain once and close
        if self._proc is not None:
            self._ctrl[STOP] = 1
            end = time.monotonic() + timeout_s
            while not self._done and time.monotonic() < end:
                self._poll()
                if not self._proc.is_alive():
                    self._poll()
                    break
                time.sleep(0.01)
            self._proc.join(max(0.0, end - time.monotonic()))
            self._poll()
            self._queues_closed = True
            for q in (self._markers_q, self._status_q):
                q.close()
                q.join_thread()
            try:
                if self._ring_path is not None:
                    os.unlink(self._ring_path)
            except OSError:
                pass
        else:
            self._stop.set()
            self._wake.set()
            assert self._thread is not None
            self._thread.join(timeout_s)

    def writer_failure(self) -> str | None:
        """Why the writer stopped while it should be running (once: later calls give None).

        The writer process can be killed from outside (kill -9, the OOM killer) and a writer
        thread can die on a full disk; either way rows stop reaching the disk while the loop
        keeps pushing them, which must not go unnoticed. The reason also becomes :attr:`error`.
        """
        if not self._started or self._reported_death:
            return None
        self._poll()
        if self._proc is not None:
            if self._proc.is_alive() or self._ctrl[STOP]:
                return None
            why = f"writer process {self._proc.pid} died (exit code {self._proc.exitcode})"
        else:
            assert self._thread is not None
            if self._thread.is_alive() or self._stop.is_set():
                return None
            why = "writer thread stopped"
        self._reported_death = True
        self.error = f"{why}{': ' + self.error if self.error else ''}; rows written {self.rows_written} of {self._head}"
        return self.error

    def first_unwritten_tick(self) -> int | None:
        """Tick of the first row pushed but never written (None when every row was written)."""
        tail = int(self._ctrl[TAIL])
        if tail >= self._head:
            return None
        return int(self._ring[tail % self.capacity, 0])

    def status(self) -> dict:
        self._poll()
        return {"directory": str(self.directory), "prefix": self.prefix, "writer": self.mode, "format": self.fmt,
                "writer_pid": self._proc.pid if self._proc is not None else None,
                "files": [str(p) for p in self.files[-3:]], "segments": len(self.files),
                "rows_written": self.rows_written, "pending_rows": self.pending_rows,
                "dropped_rows": self.dropped_rows, "error": self.error}
