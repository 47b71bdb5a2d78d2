"""The design process: payload designs run in a child process started with the daemon.

A design is seconds of CPU under the GIL; in a thread of the daemon it would delay the loop
thread (measured: ~100 overruns per swap), so every swap designs in this process and the daemon
builds the step controllers from the returned designs (plain matrices, which pickle faithfully;
a pickled step object would lose the views between its preallocated arrays).
"""
from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from avis.config import PayloadConfig, load_payload

from avis.runtime.bundle import Designer, SwapError, default_designer

log = logging.getLogger("avis.daemon")


def _designs_in_child(path: str, rate_hz: float, sensor_mask: Any) -> tuple[str, Any]:
    """Design one payload in the design process. Returns the designs (plain matrices, which
    pickle faithfully); the step controllers are built from them in the daemon, because a
    pickled step object would lose the views between its preallocated arrays."""
    try:
        return "ok", default_designer(load_payload(path), rate_hz, sensor_mask)
    except Exception as exc:  # DesignError and friends do not all survive pickling
        return "error", f"{type(exc).__name__}: {exc}"


def _orphan_guard(parent_pid: int) -> None:
    """Pool initializer: a design process whose daemon died (kill -9) exits instead of lingering
    (it holds both ends of its task queue, so it would never see end-of-file)."""
    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=watch, name="avis-orphan-guard", daemon=True).start()


def _new_pool() -> ProcessPoolExecutor:
    return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_orphan_guard, initargs=(os.getpid(),))


def _warm_up() -> bool:
    """Import the design code in the design process ahead of the first swap."""
    import avis.controllers  # noqa: F401

    return True


class DesignProcess:
    """The daemon's design process (started lazily again after it broke)."""

    def __init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None

    def start(self) -> None:
        """Start the process and import the design code in it ahead of the first swap."""
        try:
            self._pool = _new_pool()
            self._pool.submit(_warm_up)
        except OSError as exc:
            log.warning("no design process (%s): swaps will design in the daemon", exc)
            self._pool = None

    def designer(self) -> Designer:
        """A designer that runs the design in the design process; falls back to designing here
        when the process is unavailable."""
        def designer(cfg: PayloadConfig, rate_hz: float, sensor_mask: Any) -> Any:
            try:
                if self._pool is None:
                    self._pool = _new_pool()
                kind, value = self._pool.submit(_designs_in_child, cfg.path, rate_hz, sensor_mask).result()
            except (BrokenProcessPool, OSError, RuntimeError) as exc:
                log.warning("design process unavailable (%s); designing in the daemon", exc)
                self._pool = None
                return default_designer(cfg, rate_hz, sensor_mask)
            if kind == "error":
                raise SwapError(value)
            return value
        return designer

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
