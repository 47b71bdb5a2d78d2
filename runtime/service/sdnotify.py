"""systemd service notification (sd_notify protocol) with plain sockets, no extra dependency.

Under ``Type=notify`` systemd sets ``$NOTIFY_SOCKET`` (a path, or ``@name`` for the abstract
namespace); the daemon sends ``READY=1`` once the loop runs, ``WATCHDOG=1`` while it keeps
ticking (``WatchdogSec=`` in the unit, seen as ``$WATCHDOG_USEC``), ``RELOADING=1`` /
``STOPPING=1`` around SIGHUP and SIGTERM and a one-line ``STATUS=``. Outside systemd every
call is a no-op. Under ``Type=notify-reload`` systemd sends SIGHUP itself and holds
``systemctl reload`` open until ``READY=1`` follows ``RELOADING=1`` (:func:`reloading`,
:func:`reload_done`), so the command returns once the redesign is done, and the outcome is in
``systemctl status``.

Logging for the journal lives here too: under journald (``$JOURNAL_STREAM``) every line carries
its syslog priority as a ``<N>`` prefix and no timestamp of its own (:class:`JournalFormatter`).
"""
from __future__ import annotations

import logging
import os
import re
import socket
import sys
import time
from typing import Any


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


def monotonic_usec() -> int:
    """CLOCK_MONOTONIC in microseconds, as ``MONOTONIC_USEC=`` wants it."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000


def reloading(what: str) -> tuple[str, ...]:
    """The message that opens a reload under ``Type=notify-reload``: ``RELOADING=1`` with the
    monotonic time (systemd 253+ matches it to the reload it asked for; without it the reload
    job fails) and a status line."""
    return ("RELOADING=1", f"MONOTONIC_USEC={monotonic_usec()}", f"STATUS={what}")


def reload_done(status: str, error: int | None = None) -> tuple[str, ...]:
    """The message that ends a reload: ``READY=1`` (the daemon runs on either way; a rejected
    file changed nothing), the outcome as ``STATUS=`` (``systemctl status`` shows it) and, for
    a rejection, ``ERRNO=`` (``systemctl show -p StatusErrno``)."""
    out = ("READY=1", f"STATUS={status}")
    return out if error is None else out + (f"ERRNO={int(error)}",)


#: logging level -> syslog priority (sd-daemon(3): "<4>" warning, "<3>" error, ...).
SYSLOG_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}


def under_journald(stream: Any) -> bool:
    """True when ``stream`` is the journal: systemd sets ``$JOURNAL_STREAM`` to its device:inode."""
    value = os.environ.get("JOURNAL_STREAM", "")
    dev, _, ino = value.partition(":")
    if not (dev.isdigit() and ino.isdigit()):
        return False
    try:
        st = os.fstat(stream.fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return st.st_dev == int(dev) and st.st_ino == int(ino)


_CONTROL = re.compile(r"[\x00-\x08\x0a-\x1f\x7f]")


class EscapingFormatter(logging.Formatter):
    """Control characters of a message escaped (``\\n``, ``\\x1b``): a payload named with a
    newline, a path a client sent, cannot forge a second log line or drive the terminal. The
    traceback appended to an error keeps its lines."""

    def formatMessage(self, record: logging.LogRecord) -> str:
        record.message = _CONTROL.sub(lambda m: m.group(0).encode("unicode_escape").decode("ascii"),
                                      record.message)
        return super().formatMessage(record)


class JournalFormatter(EscapingFormatter):
    """``<priority>message`` on every line, no timestamp: journald stamps each entry itself
    and files it under that priority (``journalctl -p warning`` shows faults)."""

    def format(self, record: logging.LogRecord) -> str:
        prio = SYSLOG_PRIORITY.get(record.levelno, 3 if record.levelno > logging.ERROR else 6)
        text = super().format(record)
        return "\n".join(f"<{prio}>{line}" for line in text.splitlines() or [""])


def log_formatter(stream: Any, name: str = "avis") -> logging.Formatter:
    """Journal format under journald, else one timestamp and the level name."""
    if under_journald(stream):
        return JournalFormatter(f"{name}: %(message)s")
    return EscapingFormatter(f"%(asctime)s {name} %(levelname)s %(message)s")


def configure_logging(level: str | int, name: str = "avis", stream: Any = None) -> None:
    """Root logging to ``stream`` (stderr) in :func:`log_formatter`'s format; like
    ``logging.basicConfig``, nothing is added when the root logger has handlers already."""
    stream = stream if stream is not None else sys.stderr
    root = logging.getLogger()
    root.setLevel(level if isinstance(level, int) else getattr(logging, level))
    if root.handlers:
        return
    handler = logging.StreamHandler(stream)
    handler.setFormatter(log_formatter(stream, name))
    root.addHandler(handler)
