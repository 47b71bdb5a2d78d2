"""EPICS Channel Access from the daemon's side: ``avis run --epics PREFIX [--epics-control]``.

The IOC (:mod:`avis.runtime.service.epics_ioc`, caproto's asyncio server) runs in one child
process, spawned like the web process (:mod:`avis.runtime.service.web`) and built the same way:
it reads the loop's ticks from the shared-memory tap
(:class:`~avis.runtime.service.web_tap.StreamTap`, one row copy per tick on the loop's side,
the same ring the web process reads when both run) and the status over the control socket
through :class:`avis.Client`. Channel Access searches, monitors, Welch spectra and the
transmissibility all happen in the child, so the loop thread never waits for the GIL behind
them.

Writes (mode, fault reset, excitation start/stop) are refused unless ``--epics-control``: a
flag of its own, not ``--web-control``, because the two reach different people. The page
listens on loopback unless told otherwise; a CA server answers every host of the CA network
(``EPICS_CAS_INTF_ADDR_LIST``, all interfaces by default) and CA has no authentication, so
enabling page commands must not open the table to the network's writes too. Both accept the
same commands, validated by the control protocol's own parser.
"""
from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import re
from dataclasses import dataclass
from typing import Any

from avis.errors import InputError
from avis.runtime.service.sdnotify import configure_logging
from avis.runtime.service.web_tap import StreamTap, TapSpec

log = logging.getLogger("avis.epics")

#: What a PV prefix may hold: EPICS record-name characters, at most 40 of them (a PV name
#: is at most 60 characters in Channel Access clients; the longest suffix here is 19).
PREFIX = re.compile(r"[A-Za-z0-9_:.\-\[\]<>;]{1,40}")
START_TIMEOUT_S = 60.0  # the child imports numpy, scipy and caproto; a loaded 2-core machine is slow


class EpicsOptionError(InputError, ValueError):
    """An ``--epics`` option that cannot be used; the message says why."""


def check_prefix(text: str) -> str:
    """The PV prefix of ``--epics``, unchanged when valid.

    Raises
    ------
    EpicsOptionError
        Naming the option and the first character or length that is wrong.
    """
    if not isinstance(text, str) or not text:
        raise EpicsOptionError("--epics needs a PV prefix, e.g. --epics AVIS:TABLE1:")
    if len(text) > 40:
        raise EpicsOptionError(f"--epics {text[:50]!r}: a prefix of at most 40 characters, got {len(text)}")
    if not PREFIX.fullmatch(text):
        bad = next(c for c in text if not PREFIX.fullmatch(c))
        raise EpicsOptionError(f"--epics {text!r}: {bad!r} is not allowed in a PV name (letters, digits and "
                               "_ - : . [ ] < > ;)")
    return text


@dataclass(frozen=True)
class EpicsOptions:
    """What ``avis run`` asked of the EPICS process.

    Attributes
    ----------
    prefix : str or None
        PV prefix (None: no EPICS).
    control : bool
        Accept writes (mode, fault reset, excitation start/stop).
    """

    prefix: str | None = None
    control: bool = False

    @property
    def wanted(self) -> bool:
        return self.prefix is not None

    def validate(self, socket_path: str | None) -> None:
        """Refuse what cannot work, before anything starts."""
        if self.control and self.prefix is None:
            raise EpicsOptionError("--epics-control needs --epics PREFIX")
        if self.prefix is None:
            return
        check_prefix(self.prefix)
        if not socket_path:
            raise EpicsOptionError("--epics reads the daemon through its control socket: drop --no-socket")


def interfaces_exposed() -> bool:
    """True unless ``EPICS_CAS_INTF_ADDR_LIST`` names only loopback addresses."""
    import ipaddress

    names = os.environ.get("EPICS_CAS_INTF_ADDR_LIST", "").split()
    try:
        return not names or not all(ipaddress.ip_address(n).is_loopback for n in names)
    except ValueError:
        return True


def _child(socket_path: str, tap: TapSpec, prefix: str, control: bool, report_q: Any, parent_pid: int) -> None:
    import asyncio

    from avis.runtime.service.epics_ioc import serve

    configure_logging(logging.WARNING, "avis-epics")
    try:
        asyncio.run(serve(socket_path, tap, prefix, control, report_q.put, parent_pid))
    except KeyboardInterrupt:
        pass


class EpicsService:
    """The EPICS process and the tap it reads.

    Parameters
    ----------
    options : EpicsOptions
    socket_path : str
        The daemon's control socket.
    rate_hz : float
    has_base : bool
        The driver has floor sensors.
    tap : StreamTap, optional
        The web process's tap, read as well (the loop pushes into one ring); None: a tap of
        its own, removed once the child has it mapped.
    """

    def __init__(self, options: EpicsOptions, socket_path: str, rate_hz: float, has_base: bool,
                 tap: StreamTap | None = None) -> None:
        options.validate(socket_path)
        self.options = options
        self._own_tap = tap is None
        self.tap = StreamTap(rate_hz, has_base) if tap is None else tap
        if options.control and interfaces_exposed():
            log.warning("EPICS writes are enabled and the CA server answers other machines (set "
                        "EPICS_CAS_INTF_ADDR_LIST=127.0.0.1 to keep it to this one)")
        self.info: dict[str, Any] = {}
        ctx = multiprocessing.get_context("spawn")
        self._report: Any = ctx.Queue()
        self._proc = ctx.Process(target=_child, name="avis-epics", daemon=True,
                                 args=(socket_path, self.tap.spec, options.prefix, options.control, self._report,
                                       os.getpid()))

    def start(self) -> dict[str, Any]:
        """Start the process and wait until it serves. Returns ``{"prefix", "port", "pvs"}``.

        Raises
        ------
        OSError
            When the server cannot start (no free port, bad interface) or does not come up.
        """
        self._proc.start()
        try:
            got = self._report.get(timeout=START_TIMEOUT_S)
        except queue.Empty:
            self.close()
            raise OSError(f"the EPICS process did not start within {START_TIMEOUT_S:g} s") from None
        if "error" in got:
            self.close()
            raise OSError(f"EPICS (--epics {self.options.prefix}): {got['error']}")
        self.info = dict(got)
        if self._own_tap:
            self.tap.close()  # mapped by both processes now: the file can go (see WebService.start)
        return self.info

    def status(self) -> dict[str, Any]:
        return {**self.info, "control": self.options.control, "alive": self._proc.is_alive()}

    def close(self) -> None:
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5.0)
        if self._own_tap:
            self.tap.close()
