"""The web and EPICS processes' link to the daemon: requests over the control socket through
:class:`avis.Client`, the one client every caller of the socket uses, and the wait that ends
a child when its daemon goes away."""
from __future__ import annotations

import asyncio
import os
from typing import Any

from avis.client import Client, DaemonError


def control_request(path: str, line: bytes, timeout_s: float) -> dict[str, Any]:
    """One request over a new connection (blocking; run in an executor thread).

    Parameters
    ----------
    path : str
        The control socket.
    line : bytes
        The request line, as the page posted it (already validated by the protocol's parser).
    timeout_s : float
        Longest wait for the reply [s].

    Returns
    -------
    dict
        The daemon's whole reply (``ok`` false when refused).
    """
    with Client(path, timeout_s=timeout_s) as client:
        return client.send_line(line)


class StatusLink:
    """One kept connection for the status polls (a new one 4 times a second would cost the
    daemon a connection thread each); reconnects after an error."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._client: Client | None = None

    def status(self, timeout_s: float = 5.0) -> dict[str, Any]:
        """The daemon's whole ``status`` reply.

        Parameters
        ----------
        timeout_s : float
            Longest wait for the reply [s] (used when the connection is made).

        Raises
        ------
        DaemonError
            When the daemon cannot be reached; the next call connects anew.
        """
        try:
            if self._client is None:
                self._client = Client(self.path, timeout_s=timeout_s)
            return self._client.send_line(b'{"cmd":"status"}')
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Close the connection (the next :meth:`status` connects again)."""
        if self._client is not None:
            self._client.close()
        self._client = None


async def while_parent_lives(tasks: list[asyncio.Task], parent_pid: int, poll_s: float = 0.5) -> None:
    """Return when the daemon ``parent_pid`` is gone (the child is re-parented), raise the
    first error of ``tasks``; the tasks are cancelled either way.

    Parameters
    ----------
    tasks : list of asyncio.Task
        The child's work (servers, pollers).
    parent_pid : int
        The daemon's process id.
    poll_s : float
        How often the parent is checked [s].
    """
    try:
        while os.getppid() == parent_pid:
            await asyncio.sleep(poll_s)
            for t in tasks:
                if t.done() and not t.cancelled() and t.exception() is not None:
                    raise t.exception()  # type: ignore[misc]
    finally:
        for t in tasks:
            t.cancel()


__all__ = ["DaemonError", "StatusLink", "control_request", "while_parent_lives"]
