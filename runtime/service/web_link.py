"""The web process's link to the daemon: requests over the control socket (JSON lines,
avis/runtime/service/protocol.py), the same path every socket client takes."""
from __future__ import annotations

import json
import socket
from typing import Any


def control_request(path: str, line: bytes, timeout_s: float) -> dict:
    """One request over the control socket (blocking; run in an executor thread)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(path)
        s.sendall(line if line.endswith(b"\n") else line + b"\n")
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = s.recv(1 << 16)
            if not chunk:
                raise ConnectionError("the daemon closed the connection")
            buf += chunk
    return json.loads(buf)


class StatusLink:
    """One kept connection for the status polls (a new one 4 times a second would cost the
    daemon a connection thread each); reconnects after an error."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._sock: socket.socket | None = None
        self._file: Any = None

    def status(self, timeout_s: float = 5.0) -> dict:
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                self._sock.settimeout(timeout_s)
                self._sock.connect(self.path)
                self._file = self._sock.makefile("rwb")
            self._file.write(b'{"cmd":"status"}\n')
            self._file.flush()
            line = self._file.readline()
            if not line:
                raise ConnectionError("the daemon closed the connection")
            return json.loads(line)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._file.close()
            finally:
                self._sock.close()
        self._sock = self._file = None
