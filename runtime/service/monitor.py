"""The daemon's monitor thread: what watches the loop from outside it, at a fixed rate.

Every :data:`PERIOD_S` it

* logs the loop's new events (faults as warnings),
* feeds the systemd watchdog, only while the tick count advances,
* refreshes the status snapshot the control socket serves: status requests are answered from
  it, never computed per request, so fifty clients polling cost the loop no more GIL time than
  one (a fresh ``status()`` takes ~0.4 ms of GIL on the development VM),
* supervises the recorder's writer: a writer that died is reported (status, event, log) and,
  since recording is still requested, replaced by a new recording session whose first sidecar
  names the ticks that were not recorded.
"""
from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING, Any

from avis.runtime.service.protocol import encode
from avis.runtime.service.sdnotify import notify, watchdog_interval_s

if TYPE_CHECKING:  # pragma: no cover
    from avis.runtime.service.daemon import Daemon

log = logging.getLogger("avis.daemon")

#: How often the monitor runs [s]: the age a status reply may have at most.
PERIOD_S = 0.1


class Monitor:
    """The monitor of one daemon (see the module docstring)."""

    def __init__(self, daemon: "Daemon") -> None:
        self.daemon = daemon
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._snapshot: tuple[float, bytes] | None = None
        self._generation = 0  # +1 per invalidate(): a status computed across one is not kept
        self.writer_restarts = 0
        self._thread = threading.Thread(target=self._run, name="avis-monitor", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    # ---------------------------------------------------------------- status snapshot
    def status_reply(self) -> bytes:
        """The encoded ``{"ok": true, "status": ...}`` reply, at most a few periods old."""
        snap = self._snapshot
        if snap is None or time.monotonic() - snap[0] > 5 * PERIOD_S:  # not yet, or the monitor is stuck
            return self.refresh()
        return snap[1]

    def invalidate(self) -> None:
        """A command changed the daemon's state: the next status is computed afresh, so a
        client reads what it has just done (polling clients share that one computation)."""
        self._generation += 1
        self._snapshot = None

    def refresh(self) -> bytes:
        with self._lock:  # one thread computes; the others take its result
            snap = self._snapshot
            if snap is not None and time.monotonic() - snap[0] < PERIOD_S / 2:
                return snap[1]
            generation = self._generation
            status = self.daemon.status()
            status["writer_restarts"] = self.writer_restarts
            reply = encode({"ok": True, "status": status})
            # Kept only if no command changed the state meanwhile: a status begun before a mode
            # change and stored after it would be served to the client that made the change.
            if generation == self._generation:
                self._snapshot = (time.monotonic(), reply)
            return reply

    # ---------------------------------------------------------------- the thread
    def _run(self) -> None:
        interval = watchdog_interval_s()
        period = min(PERIOD_S, interval / 2) if interval else PERIOD_S
        last_n, last_tick, last_ping = 0, -1, 0.0
        while not self._stop.wait(period):
            loop = self.daemon.loop
            if loop is None:
                continue
            for e in list(loop.events):
                if e["n"] > last_n:
                    level = logging.WARNING if e["kind"] in ("fault", "sensor-lost", "error", "recorder") else logging.INFO
                    log.log(level, "[tick %d] %s: %s", e["tick"], e["kind"], e["message"])
                    last_n = e["n"]
            now = time.monotonic()
            if interval and loop.tick != last_tick and now - last_ping >= interval:
                notify("WATCHDOG=1")  # only while the loop really advances
                last_ping = now
            last_tick = loop.tick
            try:
                self._check_writer(loop)
                self.refresh()
            except Exception as exc:  # the monitor must outlive any one check
                log.error("monitor: %s: %s", type(exc).__name__, exc)

    def _check_writer(self, loop: Any) -> None:
        slot = loop.recorder
        if slot is None:
            return
        for rec in getattr(slot, "members", (slot,)):  # the archive and an ad-hoc recording beside it
            why = rec.writer_failure()
            if why is None:
                continue
            lost_from = rec.first_unwritten_tick()
            self.daemon.restart_recording(rec, why, lost_from)
            self.writer_restarts += 1
