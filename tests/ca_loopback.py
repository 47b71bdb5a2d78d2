"""Channel Access kept to this machine at free ports, for the EPICS tests (unit and HIL).

The server listens on 127.0.0.1 only, the client searches only there, beacons go to a port
a socket of this process holds (a port nobody holds answers them with ICMP "port unreachable",
which caproto logs as an error each beacon): parallel runs and an IOC elsewhere on the network
cannot collide with a test.
"""
from __future__ import annotations

import socket


def free_ca_port() -> int:
    """A port free for both TCP and UDP on 127.0.0.1 (CA searches over UDP, serves over TCP)."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as t:
            t.bind(("127.0.0.1", 0))
            port = t.getsockname()[1]
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
                try:
                    u.bind(("127.0.0.1", port))
                except OSError:
                    continue
                return int(port)
    raise RuntimeError("no port free for both TCP and UDP on 127.0.0.1")


_BEACON_SINKS: list[socket.socket] = []


def _beacon_sink() -> int:
    """A UDP port on 127.0.0.1 bound (never read) for the rest of the test session."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    _BEACON_SINKS.append(sink)
    return int(sink.getsockname()[1])


def ca_env() -> dict[str, str]:
    """The EPICS_CA_* / EPICS_CAS_* variables of a loopback-only CA at free ports."""
    repeater = str(_beacon_sink())  # beacons go there; clients are started without a repeater
    return {"EPICS_CA_SERVER_PORT": str(free_ca_port()), "EPICS_CA_REPEATER_PORT": repeater,
            "EPICS_CAS_INTF_ADDR_LIST": "127.0.0.1", "EPICS_CA_AUTO_ADDR_LIST": "NO",
            "EPICS_CA_ADDR_LIST": "127.0.0.1", "EPICS_CAS_BEACON_ADDR_LIST": "127.0.0.1",
            "EPICS_CAS_AUTO_BEACON_ADDR_LIST": "NO", "EPICS_CAS_BEACON_PORT": repeater}
