"""systemd service notification (sd_notify protocol) with plain sockets, no extra dependency.

Under ``Type=notify`` systemd sets ``$NOTIFY_SOCKET`` (a path, or ``@name`` for the abstract
namespace); the daemon sends ``READY=1`` once the loop runs, ``WATCHDOG=1`` while it keeps
ticking (``WatchdogSec=`` in the unit, seen as ``$WATCHDOG_USEC``), ``RELOADING=1`` /
``STOPPING=1`` around SIGHUP and SIGTERM and a one-line ``STATUS=``. Outside systemd every
call is a no-op.
"""
from __future__ import annotations

import os
import socket


def _address() -> str | None:
    path = os.environ.get("NOTIFY_SOCKET")
    if not path:
        return None
    return "\0" + path[1:] if path.startswith("@") else path


def notify(*states: str) -> bool:
    """Send ``KEY=value`` lines to systemd; False when not under systemd or on error."""
    address = _address()
    if address is None:
        return False
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.connect(address)
            sock.sendall("\n".join(states).encode("utf-8"))
        return True
    except OSError:
        return False


def watchdog_interval_s() -> float | None:
    """Half of the watchdog timeout systemd expects pings within (None: no watchdog for us)."""
    usec = os.environ.get("WATCHDOG_USEC")
    pid = os.environ.get("WATCHDOG_PID")
    if not usec:
        return None
    if pid and pid.isdigit() and int(pid) != os.getpid():
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 2e6 if value > 0 else None
