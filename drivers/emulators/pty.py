"""The hardware's end of a pseudo-terminal, and the transport both emulators run on it.

A separate emulator process cannot share python-can's in-process virtual bus, so the CAN
emulator speaks slcan and the serial emulator its framed protocol on the master side of a pty;
the controller's driver opens the slave side with its ordinary stack (python-can ``slcan``,
pyserial), as it would a USB adapter.
"""
from __future__ import annotations

import errno
import os
import select
import time
import tty
from pathlib import Path
from typing import Any

class PtyPort:
    """The hardware's end of a pseudo-terminal, published at a stable path (a symlink).

    The controller opens ``link_path`` as it would open /dev/serial/by-id/...; ``unplug()``
    closes the terminal (the controller's reads fail with EIO) and removes the link, and
    ``plug()`` creates a new terminal behind the same path, as udev does when a USB adapter
    comes back. The emulator keeps its own handle on the slave side so the master does not see
    EIO while the controller has the port closed.
    """

    def __init__(self, link_path: str | Path) -> None:
        self.link_path = Path(link_path)
        self._master: int | None = None
        self._slave: int | None = None
        self.plug()

    @property
    def plugged(self) -> bool:
        return self._master is not None

    @property
    def device(self) -> str:
        assert self._slave is not None
        return os.ttyname(self._slave)

    def plug(self) -> None:
        if self._master is not None:
            return
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR/LF translation: the line carries binary / slcan text
        tty.setraw(master)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = self.link_path.with_name(self.link_path.name + ".new")
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.link_path)

    def unplug(self) -> None:
        try:
            self.link_path.unlink()
        except FileNotFoundError:
            pass
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None

    def read(self, timeout_s: float) -> bytes:
        """Bytes from the controller, waiting up to ``timeout_s``; b'' when none."""
        if self._master is None:
            time.sleep(timeout_s)
            return b""
        ready, _, _ = select.select([self._master], [], [], timeout_s)
        if not ready:
            return b""
        try:
            return os.read(self._master, 65536)
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EAGAIN):
                return b""
            raise

    def write(self, data: bytes) -> None:
        """Send bytes to the controller (dropped when unplugged)."""
        view = memoryview(data)
        while view and self._master is not None:
            try:
                n = os.write(self._master, view)
            except BlockingIOError:
                select.select([], [self._master], [], 0.05)
                continue
            except OSError as exc:
                if exc.errno == errno.EIO:
                    return
                raise
            view = view[n:]

    def close(self) -> None:
        self.unplug()


class PtyTransport:
    """An emulator on the master side of a pseudo-terminal (the host opens ``port.link_path``).

    One :meth:`service` call reads what the host sent (up to ``timeout_s``), hands it to
    :meth:`_feed`, writes the emulator's answers (:meth:`_take_output`), and carries out an
    ``unplug`` fault the emulator asked for: the pty goes away for the fault's seconds of wall
    time and comes back at the same path, as a USB adapter does. Subclasses implement
    ``_feed(data)`` and ``_take_output() -> bytes`` and may extend ``_on_unplug()``.

    Parameters
    ----------
    node : LockstepNode
        The emulator (its ``unplug_request`` is served here).
    port : PtyPort
    """

    def __init__(self, node: Any, port: PtyPort) -> None:
        self.node, self.port = node, port
        self._replug_at: float | None = None
        self._stop = False

    def _feed(self, data: bytes) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _take_output(self) -> bytes:  # pragma: no cover - abstract
        raise NotImplementedError

    def _on_unplug(self) -> None:
        """Forget partial input: a new terminal starts with an empty line."""

    def service(self, timeout_s: float = 0.02) -> None:
        data = self.port.read(timeout_s)
        if data:
            self._feed(data)
        out = self._take_output()
        if out:
            self.port.write(out)
        req = self.node.unplug_request
        if req is not None:
            self.node.unplug_request = None
            self.port.unplug()
            self._on_unplug()
            self._replug_at = time.monotonic() + req.seconds
        if self._replug_at is not None and time.monotonic() >= self._replug_at:
            self._replug_at = None
            self.port.plug()

    def serve_forever(self) -> None:
        while not self._stop:
            self.service(0.02)

    def stop(self) -> None:
        self._stop = True
