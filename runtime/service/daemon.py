"""The daemon: one payload, one driver, the loop thread, the control socket, the recorder.

Threads: ``avis-loop`` runs :class:`~avis.runtime.loop.ControlLoop` (real-time when permitted);
``avis-socket`` serves the control socket (a thread per client); ``avis-recorder`` writes the
recording; ``avis-monitor`` logs the loop's events and feeds the systemd watchdog only while
the tick count advances. Payload designs run in the design process (avis.runtime.service.designer),
never on the loop's thread. The main thread only waits and handles signals (see avis.cli.run).
"""
from __future__ import annotations

import errno
import logging
import os
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any

from avis.config import ConfigError, PayloadConfig, load_payload
from avis.drivers.base import Driver, DriverError, DriverInitializationError, driver_class

from avis.runtime.bundle import Designer, SwapError, default_designer, prepare_bundle
from avis.runtime.clock import Clock, WallClock
from avis.runtime.commands import CommandRejected
from avis.runtime.loop import ControlLoop
from avis.runtime.service.designer import DesignProcess
from avis.runtime.service.epics import EpicsOptions, EpicsService
from avis.runtime.service.monitor import Monitor
from avis.runtime.service.protocol import Request, error_reply
from avis.runtime.recorder import Recorder
from avis.runtime.service.recordings import Recordings, check_target
from avis.runtime.service.redact import redacted
from avis.runtime.service.sdnotify import notify, reload_done, reloading
from avis.runtime.service.server import ControlServer
from avis.runtime.service.web import WebOptions, WebService
from avis.runtime.settings import fixed_settings_changed, runtime_settings

log = logging.getLogger("avis.daemon")

#: How long a client waits for the loop to take a command at a tick boundary [s]. Generous:
#: right after start the loop thread may still be locking memory and the recorder's writer
#: process importing numpy, which takes seconds on a loaded 2-core machine.
COMMAND_TIMEOUT_S = 15.0
#: Longest wait for a recording's writer process to start and import numpy/h5py [s] (seconds on a busy PC).
WRITER_READY_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class DaemonOptions:
    """What ``avis run`` was asked for.

    Attributes
    ----------
    config : str or None
        Payload YAML (None: the embedded default).
    driver : str
        Driver name (sim, can, serial).
    driver_options : dict
        ``key -> value`` text handed to the driver (``--driver-opt``).
    rate_hz : float or None
        Loop rate overriding ``runtime.rate_hz``.
    record_dir : str or None
        Record from the start into this folder (the always-on archive); also the default folder
        of ``recording start``, whose recordings run beside it.
    record_format : str or None
        ``csv`` or ``h5`` for ``record_dir`` (None: ``runtime.record_format`` of the payload).
    record_rotate_s : float or None
        Rotate the ``record_dir`` files after this many seconds too (None: ``runtime.record_rotate_s``).
    socket_path : str or None
        Control socket; None: no socket.
    realtime : bool or None
        Override ``runtime.realtime`` (None: the file decides).
    web : WebOptions
        The live page and the metrics endpoint (off by default).
    epics : EpicsOptions
        The EPICS Channel Access server (off by default).
    """

    config: str | None = None
    driver: str = "sim"
    driver_options: dict[str, str] = field(default_factory=dict)
    rate_hz: float | None = None
    record_dir: str | None = None
    record_format: str | None = None
    record_rotate_s: float | None = None
    socket_path: str | None = None
    realtime: bool | None = None
    web: WebOptions = field(default_factory=WebOptions)
    epics: EpicsOptions = field(default_factory=EpicsOptions)


def open_driver(name: str, cfg: PayloadConfig, rate_hz: float, options: dict[str, Any]) -> Driver:
    """Construct a driver by name (the registry in avis.drivers.base) with the payload, the loop
    rate and its options as text; each driver checks its own options (``from_options``)."""
    return driver_class(name).from_options(cfg, rate_hz, options)


class Daemon:
    """The running controller.

    Parameters
    ----------
    options : DaemonOptions
    clock : Clock, optional
        Default: a WallClock with the payload's ``runtime.spin_s``.
    driver : Driver, optional
        Use this driver object instead of constructing ``options.driver`` (tests).
    designer : callable, optional
        Controller designer (tests inject doubles).
    """

    def __init__(self, options: DaemonOptions, clock: Clock | None = None, driver: Driver | None = None,
                 designer: Designer = default_designer) -> None:
        self.options = options
        self._clock_arg = clock
        self._driver_arg = driver
        self.designer = designer
        self.loop: ControlLoop | None = None
        self.server: ControlServer | None = None
        self.web: WebService | None = None
        self.epics: EpicsService | None = None
        self.driver: Driver | None = None
        self.config_path: str | None = options.config
        self._swap_lock = threading.Lock()
        self._designs = DesignProcess()
        self._rec_lock = threading.Lock()
        self.recordings = Recordings(self._new_recorder, self._attach_recorder)
        self._done = threading.Event()
        self.monitor = Monitor(self)
        self._started_at = time.monotonic()
        self.loop_error: str | None = None
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "Daemon":
        """Load, design, activate the driver, start the loop, the socket and the monitor.

        Raises
        ------
        ConfigError, SwapError, DriverError, OSError
            With a message that says what is wrong; nothing is left running.
        """
        o = self.options
        cfg = load_payload(o.config)
        self.config_path = cfg.path
        rs = runtime_settings(cfg, o.rate_hz)
        if o.realtime is not None:
            rs = replace(rs, realtime=o.realtime)
        self.settings = rs
        self._overridden = frozenset(k for k, v in (("rate_hz", o.rate_hz), ("realtime", o.realtime)) if v is not None)
        # Start-up errors first (the bus, the ports, the socket): each names the option to
        # change, found before the controllers' design, which takes seconds.
        driver = self._driver_arg or open_driver(o.driver, cfg, rs.rate_hz, o.driver_options)
        try:
            if o.web.wanted:
                o.web.check_free()
            driver.configure()  # opens the link: a bus or port that is not there is said now
            if o.socket_path:
                self.server = ControlServer(o.socket_path, self.handle)  # bound; serves only once ticking
            log.info("payload %s (%s): designing controllers for %.0f Hz", cfg.name, cfg.path, rs.rate_hz)
            bundle = prepare_bundle(cfg, rs.rate_hz, self.designer)
            for mode, why in bundle.errors.items():
                log.warning("mode %s unavailable: %s", mode, why)
            driver.activate()
            self.driver = driver
            recorder = None
            if o.record_dir:
                recorder = self.recordings.start_archive(o.record_dir, o.record_format or rs.record_format,
                                                         o.record_rotate_s or rs.record_rotate_s)
            clock = self._clock_arg or WallClock(rs.spin_s)
            self.loop = ControlLoop(driver, bundle, rs, clock, recorder, apply_rt=isinstance(clock, WallClock))
            if o.web.wanted:  # validates the addresses before the loop starts
                self.web = WebService(o.web, o.socket_path or "", rs.rate_hz, driver.has_base_sensors)
                self.loop.tap = self.web.tap
            if o.epics.wanted:  # one ring for both readers: the loop copies each tick once
                self.epics = EpicsService(o.epics, o.socket_path or "", rs.rate_hz, driver.has_base_sensors,
                                          tap=self.web.tap if self.web is not None else None)
                self.loop.tap = self.epics.tap
        except BaseException:
            driver.close()
            if self.server is not None:
                self.server.close()
                self.server = None
            raise
        loop_thread = threading.Thread(target=self._run_loop, name="avis-loop", daemon=True)
        loop_thread.start()
        self.monitor.start()
        self._threads = [loop_thread]
        # Ready once the loop has really ticked (and set up its scheduling).
        t_end = time.monotonic() + 30.0
        # (the loop records its scheduling before its first tick, so two ticks imply it)
        while self.loop.tick < 2 and not self._done.is_set() and time.monotonic() < t_end:
            time.sleep(0.002)
        self._refuse_a_silent_link()
        # Serve requests only now: a client that connected earlier waits in the listen backlog
        # instead of reading a loop that has not ticked or having its command time out while
        # the loop thread is still setting up (a refused first mode request in CI).
        if self.epics is not None:  # before the web process, which removes the shared ring's file once mapped
            try:
                log.info("EPICS process serving: %s", self.epics.start())
                self.monitor.invalidate()
            except OSError:
                self.shutdown("the EPICS server could not start")
                self.wait(10.0)
                self.close()
                raise
        if self.web is not None:  # before the socket serves, so a status shows its addresses
            try:
                log.info("web process listening: %s", self.web.start())
                self.monitor.invalidate()  # the next status carries the web view's addresses
            except OSError:
                self.shutdown("the web view could not start")
                self.wait(10.0)
                self.close()
                raise
        if self.server is not None:
            self.server.start()
        rt = self.loop.realtime or {}
        log.info("running: driver %s, %.0f Hz, scheduler %s%s, mlock %s, socket %s", driver.name, rs.rate_hz,
                 rt.get("scheduler"), f" ({rt['scheduler_error']})" if rt.get("scheduler_error") else "",
                 rt.get("mlock") or rt.get("mlock_error"), o.socket_path)
        if self.designer is default_designer:
            self._designs.start()  # now, so a swap costs only its design
        notify("READY=1", f"STATUS=running {cfg.name} passive at {rs.rate_hz:.0f} Hz")
        return self

    def _refuse_a_silent_link(self) -> None:
        """A link driver that has not delivered one sample while its first ticks already latched
        a fault (a virtual bus with no node on it, an emulator not started, a board not powered)
        is a start-up error, not a daemon that runs faulted from tick 2."""
        loop, driver = self.loop, self.driver
        stats = getattr(driver, "stats", None)
        if loop is None or stats is None or not hasattr(stats, "samples"):
            return  # the simulated plant, or a driver without link counters

        def heard() -> bool:
            return bool(stats.samples or stats.frames_rx)

        # The fault may latch a few reads after tick 2: wait for a sample or a fault.
        end = time.monotonic() + 1.0 + 5 * float(getattr(getattr(driver, "settings", None), "read_timeout_s", 0.1))
        while not heard() and loop.supervisor.fault is None and not self._done.is_set() and time.monotonic() < end:
            time.sleep(0.005)
        fault = loop.supervisor.fault
        if fault is None or heard():
            return
        where = getattr(driver, "where", driver.name if driver is not None else "?")
        self.shutdown("no answer from the hardware")
        self.wait(10.0)
        self.close()
        raise DriverInitializationError(
            f"{where}: no answer in the first ticks ({fault.code}: {fault.message}); is the node powered and on "
            f"this bus / port (for the emulator: avis emulate {driver.name if driver is not None else '...'}), "
            "or are --driver-opt interface/channel/port wrong?")

    def _run_loop(self) -> None:
        try:
            self.loop.run()  # type: ignore[union-attr]
        except BaseException as exc:  # the loop already set the forces to zero
            self.loop_error = f"{type(exc).__name__}: {exc}"
            log.error("control loop died: %s (forces set to zero)", self.loop_error)
        finally:
            self._done.set()

    def shutdown(self, reason: str = "shutdown requested") -> None:
        """Ramp the forces to zero and stop (safe to call from a signal handler)."""
        if self.loop is not None:
            notify("STOPPING=1")
            self.loop.request_stop(reason)
        else:
            self._done.set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait for the loop to stop (polling, so the main thread keeps handling signals)."""
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while not self._done.wait(0.1):
            if end is not None and time.monotonic() > end:
                return False
        return True

    def close(self) -> int:
        """After the loop stopped: close socket, recorder, driver. Returns the exit status."""
        self.monitor.stop()
        if self.epics is not None:
            self.epics.close()
            self.epics = None
        if self.web is not None:
            self.web.close()
            self.web = None
        if self.server is not None:
            self.server.close()
            self.server = None
        self._designs.close()
        self.recordings.close("the daemon is stopping" if not self.loop_error else
                              f"the daemon is stopping (control loop died: {self.loop_error})")
        if self.driver is not None:
            try:
                self.driver.close()
            except DriverError as exc:
                log.error("closing the driver: %s", exc)
        if self.loop_error:
            return 1
        return 0

    # ------------------------------------------------------------------ recording
    def _new_recorder(self, directory: str | None, fmt: str = "csv", rotate_s: float | None = None) -> Recorder:
        rs = self.settings
        d = str(check_target(directory or self.options.record_dir or "avis-recordings"))  # OSError says why
        meta = {"mode": "open_loop", "payload": None}
        prefix = self.recordings.unique_prefix(d)
        # A writer process: CSV formatting or compression in a thread would hold the GIL against the loop.
        rec = Recorder(d, rs.rate_hz, self.driver.has_base_sensors if self.driver else True, meta,
                       flush_s=rs.record_flush_s, rotate_bytes=int(rs.record_rotate_mb * 1e6),
                       buffer_s=rs.record_buffer_s, writer="process", fmt=fmt, rotate_s=rotate_s, prefix=prefix)
        # Started only once its writer runs with its imports done: a spawned writer on a busy PC
        # took longer than the ring held, and the first seconds of every recording were lost.
        if not rec.wait_ready(WRITER_READY_TIMEOUT_S):
            why = rec.error
            rec.close(timeout_s=1.0)
            raise OSError(f"the recording's writer did not come up: {why}")
        return rec

    def _attach_recorder(self, slot: Any, note: str | None) -> Any:
        return self._loop_call(self.loop.attach_recorder(slot, note=note))  # type: ignore[union-attr]

    # ------------------------------------------------------------------ requests
    def _loop_call(self, fut) -> Any:
        try:
            return fut.result(COMMAND_TIMEOUT_S)
        except TimeoutError:
            raise CommandRejected("the control loop did not take the command (is it running?)") from None

    def swap(self, path: str | None) -> dict:
        """Load, design and check a payload off the loop thread, then install it at a tick boundary."""
        if not self._swap_lock.acquire(blocking=False):
            raise CommandRejected("a payload swap is already in progress")
        try:
            try:
                result = self._swap(path)
            except CommandRejected as exc:
                log.warning("payload swap rejected (%s): %s", path or "the embedded default", exc)
                raise
            log.info("payload swap accepted: %s (%s) in mode %s%s", result.get("payload"), self.config_path,
                     result.get("mode"), "".join(f"; mode {m} unavailable: {why}"
                                                 for m, why in result.get("unavailable", {}).items()))
            return result
        finally:
            self._swap_lock.release()

    def _swap(self, path: str | None) -> dict:
        try:
            cfg = load_payload(path)  # one bounded read; the design uses these bytes
        except ConfigError as exc:
            # The log (read by the administrator) has the exact reason; the reply does not.
            log.info("payload %s not loaded: %s", path, exc)
            raise CommandRejected(f"payload not changed: {redacted(exc)}") from None
        fixed = fixed_settings_changed(self.settings, cfg, self._overridden)
        if fixed:
            raise CommandRejected(f"payload not changed: {cfg.path}: {fixed} cannot change while the daemon "
                                  "runs (the loop was set up for them at start); restart the daemon to change it")
        designer = self._designs.designer() if self.designer is default_designer else self.designer
        try:
            bundle = prepare_bundle(cfg, self.settings.rate_hz, designer)
        except SwapError as exc:
            raise CommandRejected(f"payload not changed: {exc}") from None
        result = self._loop_call(self.loop.install(bundle))  # type: ignore[union-attr]
        self.config_path = cfg.path
        if bundle.errors:
            result["unavailable"] = dict(bundle.errors)
        return result

    def reload(self) -> dict:
        """SIGHUP: the current payload file again, the same way as a swap; systemd learns the
        outcome (Type=notify-reload: RELOADING=1 + MONOTONIC_USEC, then READY=1 and STATUS=)."""
        notify(*reloading(f"reloading {self.config_path}"))
        try:
            result = self.swap(self.config_path)
        except Exception as exc:
            notify(*reload_done(f"reload rejected, payload unchanged: {exc}", errno.EINVAL))
            raise
        notify(*reload_done(f"reloaded {result.get('payload')} ({self.config_path}), mode {result.get('mode')}"))
        return result

    def handle(self, req: Request) -> dict | bytes:
        """Carry out one validated request; the reply's ``ok`` says whether it was done."""
        if req.cmd == "status":
            return self._handle(req)
        try:
            return self._handle(req)
        finally:
            self.monitor.invalidate()

    def _handle(self, req: Request) -> dict | bytes:
        loop = self.loop
        if loop is None:
            return error_reply("the daemon is not running", req.id)
        a = req.args
        try:
            if req.cmd == "status":
                return self.monitor.status_reply()  # the snapshot, never computed per request
            if req.cmd == "shutdown":
                self.shutdown("shutdown requested over the control socket")
                return {"ok": True, "stopping": True}
            if not loop.running or self._done.is_set():
                return error_reply("the control loop is not running")
            if req.cmd == "mode":
                return {"ok": True, **self._loop_call(loop.set_mode(a["mode"]))}
            if req.cmd == "payload":
                return {"ok": True, **self.swap(a["path"])}
            if req.cmd == "reload":
                return {"ok": True, **self.reload()}
            if req.cmd == "fault-reset":
                return {"ok": True, **self._loop_call(loop.reset_fault())}
            if req.cmd == "excitation":
                if a["action"] == "stop":
                    return {"ok": True, **self._loop_call(loop.stop_excitation())}
                try:
                    fut = loop.start_excitation(a["spec"])
                except ValueError as exc:  # e.g. band above Nyquist at this rate
                    return error_reply(f"excitation: {exc}")
                return {"ok": True, **self._loop_call(fut)}
            if req.cmd == "recording":
                return self._recording(a)
        except CommandRejected as exc:
            return error_reply(str(exc))
        return error_reply(f"command {req.cmd!r} not handled")  # pragma: no cover - protocol lists them all

    def _recording(self, a: dict) -> dict:
        recs = self.recordings
        with self._rec_lock:
            if a["action"] == "stop":
                target = a.get("target", "recording")
                old = recs.stop(prefix=a.get("prefix"), target=target)
                archive = None if recs.archive is None else str(recs.archive.directory)
                if old is None:
                    running = recs.adhoc.prefix if recs.adhoc is not None else None
                    why = (f"recording {a['prefix']} is not running" + (f" (the running one is {running})"
                                                                         if running else "")) if a.get("prefix") \
                        else f"no {'archive' if target == 'archive' else 'ad-hoc recording'} is running"
                    return {"ok": True, "recording": recs.adhoc is not None or archive is not None,
                            "was_recording": False, "note": why + (f"; the archive {archive} continues"
                                                                   if archive and target != "archive" else ""),
                            "archive": archive}
                return {"ok": True, "recording": recs.adhoc is not None or archive is not None,
                        "files": [str(p) for p in old.files], "rows": old.rows_written,
                        "dropped_rows": old.dropped_rows,
                        "drops": [{"first_tick": f, "last_tick": l, "rows": n} for f, l, n in old.drops],
                        "archive": archive}
            try:
                rec = recs.start(a.get("dir") or self.options.record_dir or "avis-recordings")
            except OSError as exc:
                log.warning("recording: cannot record into %s: %s", a.get("dir"), exc)
                return error_reply(f"cannot record into {a.get('dir')}: {exc}")
            return {"ok": True, "recording": True, "directory": str(rec.directory), "prefix": rec.prefix,
                    "archive": None if recs.archive is None else str(recs.archive.directory)}

    def restart_recording(self, old: Recorder, why: str, lost_from: int | None) -> None:
        """The recorder's writer died while recording (the monitor saw it): say so everywhere and
        record on in a new session whose first sidecar names the ticks that were lost."""
        loop = self.loop
        if loop is None:
            return
        log.error("recording: %s; starting a new session", why)
        gap = "" if lost_from is None else f"ticks {lost_from} to {{tick}} were not recorded: "
        note = f"{gap}the writer of session {old.prefix} died ({why.split(';')[0]})"
        with self._rec_lock:
            restarted = self.recordings.replace(old, note) is not None
        # The event says what happened, after it happened (a full disk: no new session).
        loop.post_event("recorder", f"{why}; " + ("recording continues in a new session" if restarted
                                                  else "recording stopped: cannot restart the writer"))
        old.close(timeout_s=1.0)

    def status(self) -> dict:
        loop = self.loop
        st = loop.status() if loop is not None else {}
        st.update(uptime_s=time.monotonic() - self._started_at, pid=os.getpid(), config=self.config_path,
                  socket=self.options.socket_path, loop_error=self.loop_error,
                  python=sys.version.split()[0], web=None if self.web is None else self.web.status(),
                  epics=None if self.epics is None else self.epics.status())
        return st
