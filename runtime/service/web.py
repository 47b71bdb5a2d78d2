"""The live web view and the metrics endpoint, from the daemon's side.

``avis run --web [ADDR]`` and/or ``--metrics ADDR`` start one child process (spawned, never
forked from the threaded daemon) that serves the page (:mod:`avis.runtime.service.web_app`)
and ``/metrics``. The daemon's part is small: a :class:`~avis.runtime.service.web_tap.StreamTap`
the loop copies each tick into, and the process. Everything else (HTTP, JSON, FFTs) happens in
the child, so the loop thread never waits for the GIL behind it (the recorder's writer runs in
a process for the same reason; docs/runtime.md has the measurements).

Addresses: ``HOST:PORT`` (``127.0.0.1:8765``, ``[::1]:8765``, ``localhost:0`` for any free
port) or ``unix:PATH`` (a socket file, mode 0660). Without ADDR the page listens on
``127.0.0.1:8765``: only this machine. A non-loopback host is allowed when given explicitly and
logged as a warning; the page is read-only unless ``--web-control``.
"""
from __future__ import annotations

import asyncio
import errno
import ipaddress
import logging
import multiprocessing
import os
import queue
import re
import socket
from dataclasses import dataclass
from typing import Any

from avis.errors import InputError
from avis.runtime.service.sdnotify import configure_logging
from avis.runtime.service.web_tap import StreamTap, TapSpec

log = logging.getLogger("avis.web")

DEFAULT_WEB_ADDR = "127.0.0.1:8765"
#: What --web-host accepts: a DNS name or an IPv4 literal, or an IPv6 literal in brackets.
HOST_NAME = re.compile(r"(?=.{1,253}$)[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                       r"(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*|\[[0-9A-Fa-f:.]+\]")
START_TIMEOUT_S = 60.0  # the child imports numpy, scipy and aiohttp; a loaded 2-core CI machine is slow


class AddressError(InputError, ValueError):
    """An address for --web or --metrics that cannot be used; the message says why."""


def parse_address(text: str, option: str = "--web") -> tuple:
    """``("tcp", host, port)`` or ``("unix", path)`` from ``HOST:PORT`` or ``unix:PATH``.

    Raises
    ------
    AddressError
        Naming the option and what is wrong.
    """
    t = text.strip()
    if t.startswith("unix:"):
        path = t[5:]
        if not path:
            raise AddressError(f"{option} {text!r}: unix: needs a path, e.g. unix:/run/avis/web.sock")
        return ("unix", os.path.abspath(path))
    if t.startswith("["):
        host, sep, port = t[1:].partition("]:")
        if not sep:
            raise AddressError(f"{option} {text!r}: an IPv6 address is written [ADDR]:PORT")
    else:
        host, sep, port = t.rpartition(":")
        if not sep or not host:
            raise AddressError(f"{option} {text!r}: expected HOST:PORT (e.g. 127.0.0.1:8765) or unix:PATH")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise AddressError(f"{option} {text!r}: port must be a number 0..65535, got {port!r}")
    return ("tcp", host, int(port))


def check_free(addr: tuple, option: str, text: str) -> None:
    """Refuse a TCP address another program already listens on, before the daemon designs its
    controllers (seconds) and starts the web process (which would find it only then).

    Parameters
    ----------
    addr : tuple
        From :func:`parse_address`; Unix sockets and port 0 (any free port) always pass.
    option : str
        ``--web`` or ``--metrics``, for the message.
    text : str
        The address as given.

    Raises
    ------
    AddressError
        Naming the option, the address and the option to change.
    """
    if addr[0] != "tcp" or addr[2] == 0:
        return
    host, port = addr[1], addr[2]
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise AddressError(f"{option} {text}: cannot resolve {host!r} ({exc.strerror}); give an address of this "
                           f"machine, e.g. {option} 127.0.0.1:{port}") from None
    family, kind, proto, _, where = infos[0]
    probe = socket.socket(family, kind, proto)
    try:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds: TIME_WAIT is no conflict
        probe.bind(where)
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            why = "the address is in use (another avis, or another program, listens there)"
        elif exc.errno == errno.EACCES:
            why = "permission denied (ports below 1024 need privileges)"
        elif exc.errno == errno.EADDRNOTAVAIL:
            why = "not an address of this machine"
        else:
            why = exc.strerror or str(exc)
        raise AddressError(f"{option} {text}: {why}; choose another with {option} HOST:PORT "
                           f"({option} {host}:0 takes any free port)") from None
    finally:
        probe.close()


def is_loopback(addr: tuple) -> bool:
    """True for a Unix socket or a loopback host (only this machine can connect)."""
    if addr[0] == "unix":
        return True
    if addr[1] == "localhost":
        return True
    try:
        return ipaddress.ip_address(addr[1]).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class WebOptions:
    """What ``avis run`` asked of the web process.

    Attributes
    ----------
    web_addr : str or None
        Page address (None: no page).
    metrics_addr : str or None
        ``/metrics`` address (None: no metrics; the page serves ``/metrics`` too).
    control : bool
        Accept commands from the page (mode, fault-reset, excitation).
    host_names : tuple of str
        Further names the page and metrics are reached as (``--web-host``: a DNS name of the
        controller PC, a reverse proxy's public name); every other Host is refused.
    """

    web_addr: str | None = None
    metrics_addr: str | None = None
    control: bool = False
    host_names: tuple[str, ...] = ()

    @property
    def wanted(self) -> bool:
        return self.web_addr is not None or self.metrics_addr is not None

    def validate(self, socket_path: str | None) -> tuple[tuple | None, tuple | None]:
        """Parsed addresses; refuses what cannot work, before anything starts."""
        web = parse_address(self.web_addr, "--web") if self.web_addr is not None else None
        met = parse_address(self.metrics_addr, "--metrics") if self.metrics_addr is not None else None
        if (web or met) and not socket_path:
            raise AddressError("--web and --metrics read the daemon through its control socket: drop --no-socket")
        if self.control and web is None:
            raise AddressError("--web-control needs --web")
        for name in self.host_names:
            if not HOST_NAME.fullmatch(name):
                raise AddressError(f"--web-host {name!r}: a host name (letters, digits, '-', '.'), an IPv4 address "
                                   "or an [IPv6] address, without port")
        if self.host_names and not (web or met):
            raise AddressError("--web-host needs --web or --metrics")
        if web and met and web == met and not (web[0] == "tcp" and web[2] == 0):
            raise AddressError(f"--web and --metrics both ask for {self.web_addr}; use one (the page serves "
                               "/metrics too) or two addresses")
        return web, met

    def check_free(self) -> None:
        """:func:`check_free` for both addresses (the daemon calls it before its design)."""
        for option, text in (("--web", self.web_addr), ("--metrics", self.metrics_addr)):
            if text is not None:
                check_free(parse_address(text, option), option, text)


def _child(socket_path: str, tap: TapSpec | None, web_addr: tuple | None, metrics_addr: tuple | None,
           control: bool, report_q: Any, parent_pid: int, host_names: tuple[str, ...] = ()) -> None:
    from avis.runtime.service.web_app import serve

    configure_logging(logging.WARNING, "avis-web")
    try:
        asyncio.run(serve(socket_path, tap, web_addr, metrics_addr, control, report_q.put, parent_pid, host_names))
    except KeyboardInterrupt:
        pass


class WebService:
    """The web process and the tap it reads.

    Parameters
    ----------
    options : WebOptions
    socket_path : str
        The daemon's control socket.
    rate_hz : float
    has_base : bool
        The driver has floor sensors (the transmissibility needs them).
    """

    def __init__(self, options: WebOptions, socket_path: str, rate_hz: float, has_base: bool) -> None:
        self.options = options
        self.web_addr, self.metrics_addr = options.validate(socket_path)
        for name, addr in (("web view", self.web_addr), ("metrics", self.metrics_addr)):
            if addr is not None and not is_loopback(addr):
                log.warning("%s listens on %s:%s, reachable from other machines%s", name, addr[1], addr[2],
                            "; commands are enabled" if options.control and name == "web view" else "")
        # The page and /metrics (its physical signals) read the loop's ticks from the tap.
        self.tap = StreamTap(rate_hz, has_base)
        self.urls: dict[str, str] = {}
        ctx = multiprocessing.get_context("spawn")
        self._report: Any = ctx.Queue()
        self._proc = ctx.Process(target=_child, name="avis-web", daemon=True,
                                 args=(socket_path, None if self.tap is None else self.tap.spec, self.web_addr,
                                       self.metrics_addr, options.control, self._report, os.getpid(),
                                       tuple(options.host_names)))

    def start(self) -> dict[str, str]:
        """Start the process and wait until it listens. Returns ``{"web": URL, "metrics": URL}``.

        Raises
        ------
        OSError
            When the process cannot listen (address in use, permission) or does not come up.
        """
        self._proc.start()
        try:
            got = self._report.get(timeout=START_TIMEOUT_S)
        except queue.Empty:
            self.close()
            raise OSError(f"the web process did not start within {START_TIMEOUT_S:g} s") from None
        if "error" in got:
            self.close()
            raise OSError(f"web view: {got['error']}")
        self.urls = dict(got)
        if self.tap is not None:
            # Both processes have the ring mapped now: its file can go, so a daemon killed
            # with -9 leaves nothing behind in /dev/shm.
            self.tap.close()
        return self.urls

    def status(self) -> dict[str, Any]:
        return {"urls": self.urls, "control": self.options.control, "alive": self._proc.is_alive()}

    def close(self) -> None:
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5.0)
        if self.tap is not None:
            self.tap.close()
        for addr in (self.web_addr, self.metrics_addr):
            if addr is not None and addr[0] == "unix" and self.urls:  # a socket file it served
                try:
                    os.unlink(addr[1])
                except OSError:
                    pass
