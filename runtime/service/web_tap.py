"""The loop's live tap: a shared-memory ring of every tick, read by the web process.

The web view and the metrics run in a child process (:mod:`avis.runtime.service.web`), so
their Python work (JSON, FFTs, HTTP) never takes the GIL from the loop thread. The loop's only
cost is one row copy per tick into a preallocated ring in a memory-mapped file (``/dev/shm``),
the same compiled row copy the recorder uses, no allocation, no lock, never blocking. The
reader decimates, analyses and streams off the hot path; when it falls more than a ring behind
it skips ahead and counts the lost rows.

Row layout: the recording columns of :func:`avis.runtime.recorder.session_columns` with the
floor sensors always present (zeros when the driver has none): ``tick, u1..u4, y1..y4,
b1..b4, e1..e4, fault, seq``. Control words after the ring: ``[0]`` rows pushed (head),
``[1]`` 1 when the driver has floor sensors.

Consistency without a lock: the writer fills a row, then publishes the new head. A reader
copies the rows it wants, then re-reads the head; rows the writer may have overwritten in the
meantime (older than ``head_after - capacity``) are dropped from the copy.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from avis import kernels
from avis.runtime.recorder import session_columns

COLUMNS = tuple(["tick"] + session_columns(True)[1:])
NCOLS = len(COLUMNS)
_IU, _IY, _IB, _IE, _IFAULT = 1, 5, 9, 13, 17
_NCTRL = 8


def _map(path: str, capacity: int, mode: Literal["r", "w+"]) -> tuple[np.ndarray, np.ndarray]:
    mm = np.memmap(path, dtype=np.float64, mode=mode, shape=(capacity * NCOLS + _NCTRL,))
    # Plain ndarray views (np.memmap's Python __getitem__ costs ~0.3 us per access).
    ring = mm[:capacity * NCOLS].reshape(capacity, NCOLS).view(np.ndarray)
    ctrl = mm[capacity * NCOLS:].view(np.int64).view(np.ndarray)
    return ring, ctrl


class StreamTap:
    """Writer side, owned by the daemon, pushed to by the loop thread.

    Parameters
    ----------
    rate_hz : float
        Loop rate [Hz].
    has_base : bool
        The driver delivers floor accelerations b1..b4.
    buffer_s : float
        Ring length [s of ticks]; the reader polls every 50-100 ms, so 4 s is ample.
    """

    def __init__(self, rate_hz: float, has_base: bool, buffer_s: float = 4.0) -> None:
        self.rate_hz = float(rate_hz)
        self.capacity = max(256, int(buffer_s * rate_hz))
        shm = Path("/dev/shm") if Path("/dev/shm").is_dir() else Path(tempfile.gettempdir())
        fd, self.path = tempfile.mkstemp(prefix="avis-tap-", dir=shm)
        os.close(fd)
        self._ring, self._ctrl = _map(self.path, self.capacity, "w+")
        self._ctrl[:] = 0
        self._ctrl[1] = int(has_base)
        self._head = 0
        # The head as a memoryview item: publishing it costs ~40 ns, a numpy item ~80 ns.
        self._head_mv = self._ctrl.data
        self._kern = None if kernels.compiled is None else kernels.compiled.rec_new(
            self._ring, NCOLS, _IU, _IY, _IB, _IE, _IFAULT)
        self._kern_row = None if kernels.compiled is None else kernels.compiled.rec_row
        if self._kern is not None:
            self.push = self._push_compiled  # type: ignore[method-assign]

    def _push_compiled(self, tick: int, u: np.ndarray, y: np.ndarray, b: np.ndarray | None, e: np.ndarray,
                       fault: float, seq: int) -> None:
        head = self._head
        self._kern_row(self._kern, head % self.capacity, tick, u, y, b, e, fault, seq)  # type: ignore[misc]
        self._head = head = head + 1
        self._head_mv[0] = head

    def push(self, tick: int, u: np.ndarray, y: np.ndarray, b: np.ndarray | None, e: np.ndarray,
             fault: float, seq: int) -> None:
        """One tick's row (loop thread; a row copy, then the head is published). With the
        compiled kernels this is the recorder's row copy (one C call)."""
        head = self._head
        row = self._ring[head % self.capacity]
        row[0] = tick
        row[_IU:_IU + 4] = u
        row[_IY:_IY + 4] = y
        if b is None:
            row[_IB:_IB + 4] = 0.0
        else:
            row[_IB:_IB + 4] = b
        row[_IE:_IE + 4] = e
        row[_IFAULT] = fault
        row[_IFAULT + 1] = seq
        self._head = head + 1
        self._head_mv[0] = head + 1

    @property
    def spec(self) -> "TapSpec":
        """What a reader in another process needs to open the ring."""
        return TapSpec(self.path, self.capacity, self.rate_hz)

    def close(self) -> None:
        """Remove the ring file (readers that still map it keep their mapping)."""
        try:
            os.unlink(self.path)
        except OSError:
            pass


@dataclass(frozen=True)
class TapSpec:
    """Where a tap lives: the ring file, its capacity [rows], the loop rate [Hz]."""

    path: str
    capacity: int
    rate_hz: float


class TapReader:
    """Reader side (the web process): new rows since the last read, in order.

    Parameters
    ----------
    spec : TapSpec
    """

    def __init__(self, spec: TapSpec) -> None:
        self.spec = spec
        self.capacity = spec.capacity
        self._ring, self._ctrl = _map(spec.path, spec.capacity, "r")
        self.position = int(self._ctrl[0])  # start at "now": history before the page opened is not wanted
        self.lost_rows = 0

    @property
    def has_base(self) -> bool:
        return bool(self._ctrl[1])

    def read(self, max_rows: int | None = None) -> np.ndarray:
        """Rows pushed since the previous call (at most ``max_rows``, the newest), shape (n, NCOLS).

        Rows overwritten before they could be read are skipped and counted in :attr:`lost_rows`.
        """
        head = int(self._ctrl[0])
        start = max(self.position, head - self.capacity)
        if max_rows is not None:
            start = max(start, head - max_rows)
        self.lost_rows += start - self.position
        if head <= start:
            self.position = head
            return np.empty((0, NCOLS))
        block = self._ring[np.arange(start, head) % self.capacity]  # fancy indexing copies
        after = int(self._ctrl[0])
        # Row r shares its slot with row r + capacity, which the writer may be filling right now.
        overwritten = after - self.capacity - start + 1
        if overwritten > 0:
            block = block[overwritten:]
            self.lost_rows += overwritten
        self.position = head
        return block
