"""Who the live page and ``/metrics`` answer: Host and Origin checked against the server's own
addresses, never against what the request says of itself.

DNS rebinding: a page on ``attacker.example`` points its own name at 127.0.0.1 and the
browser, believing it same-origin, sends ``Host: attacker.example:8765`` and ``Origin:
http://attacker.example:8765`` to the table's page. A check that accepts any Host "that starts
with 127." or compares Origin with Host lets it in (``127.0.0.1.rebind.attacker.example``,
``127.attacker.example``, ``[::1].evil``, ``127.0.0.1:8765@evil`` all did). So:

* **Host** must be, exactly (case aside), one of the names the server is reachable as: the
  address it is bound to with its port, ``localhost`` and the loopback literals when it is
  bound to a loopback address, and the names the operator gave explicitly (``avis run
  --web-host NAME``). Nothing is parsed out of the header: it is looked up in that set, so no
  spelling can smuggle a name past the check.
* **Origin**, when a browser sends one, must be ``http://`` + one of those same names: the
  server's own origin list. A missing Origin is a non-browser client (curl, a script), which a
  rebinding page cannot be.

A server bound to every address (``0.0.0.0``, ``::``) answers the loopback names and the
explicit names only: which names reach it from the network is the operator's to say.
"""
from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from typing import Iterable

from avis.runtime.service.web import is_loopback

#: Names a loopback-bound server is reachable as from this machine.
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "[::1]")


def _literal(host: str) -> str:
    """The Host-header spelling of a bind address: IPv6 in brackets, names lowercased."""
    h = host.strip().lower().strip("[]")
    try:
        ip = ipaddress.ip_address(h)
    except ValueError:
        return h
    return f"[{ip.compressed}]" if ip.version == 6 else ip.compressed


def _is_wildcard(host: str) -> bool:
    try:
        return ipaddress.ip_address(host.strip().strip("[]")).is_unspecified
    except ValueError:
        return False


@dataclass(frozen=True)
class HostGuard:
    """The Host values and browser origins one listening site answers.

    Attributes
    ----------
    hosts : frozenset of str
        Accepted ``Host`` header values, lowercase, with the port (and without it on port 80).
    origins : frozenset of str
        Accepted ``Origin`` header values (``http://`` + a host).
    """

    hosts: frozenset[str]
    origins: frozenset[str]

    @classmethod
    def for_site(cls, bind_host: str, port: int, names: Iterable[str] = ()) -> "HostGuard":
        """The guard of a TCP site bound to ``bind_host:port``.

        Parameters
        ----------
        bind_host : str
            The address the site is bound to (``127.0.0.1``, ``::1``, ``localhost``,
            ``192.0.2.7``, ``0.0.0.0``).
        port : int
            The port it listens on (after binding: the real one when 0 was asked for).
        names : iterable of str
            Further host names the operator says the site is reached as (``--web-host``).

        Returns
        -------
        HostGuard
        """
        base: set[str] = {_literal(n) for n in names if n.strip()}
        if is_loopback(("tcp", bind_host.strip().strip("[]").lower(), port)):
            base |= set(LOOPBACK_NAMES)
        if _is_wildcard(bind_host):
            base |= set(LOOPBACK_NAMES)  # the machine itself; other names only when given
        else:
            base.add(_literal(bind_host))
        hosts = {f"{h}:{port}" for h in base}
        if port == 80:
            hosts |= base
        return cls(frozenset(hosts), frozenset(f"http://{h}" for h in hosts))

    def host_ok(self, host: str | None) -> bool:
        """Whether a request's ``Host`` header names this server.

        Parameters
        ----------
        host : str or None
            The header as received (None: absent, refused: HTTP/1.1 requires it).
        """
        return host is not None and host.lower() in self.hosts

    def origin_ok(self, origin: str | None) -> bool:
        """Whether a request's ``Origin`` header is one of this server's own origins.

        Parameters
        ----------
        origin : str or None
            The header as received (None: a non-browser client, accepted).
        """
        return origin is None or origin.lower() in self.origins

    def describe(self) -> str:
        """The accepted hosts, for a refusal's message."""
        return ", ".join(sorted(self.hosts))
