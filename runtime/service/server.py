"""The control socket: a Unix domain stream socket (mode 0660) speaking JSON lines.

Each connection gets a thread that reads request lines, validates them
(avis.runtime.service.protocol), hands valid ones to the daemon's handler and writes one reply line per
request. Nothing a client sends reaches the loop unvalidated, and no client error, however
malformed, does more than earn an error reply.

What keeps clients from taking the loop's time: at most :data:`MAX_CONNECTIONS` at once (one
more is told so and closed), a listen backlog of :data:`BACKLOG` (a burst of connects waits
instead of failing with EAGAIN), request lines of at most MAX_LINE_BYTES, and a handler that
answers status from a snapshot (the daemon refreshes it at a fixed rate, whatever the number
of clients). A handler may return the reply already encoded (bytes) to skip the encoding.
"""
from __future__ import annotations

import json
import os
import socket
import socketserver
import stat
import struct
import threading
import time
from pathlib import Path
from typing import Any, Callable

from avis.runtime.service.protocol import MAX_LINE_BYTES, ProtocolError, Request, encode, error_reply, parse_request
from avis.errors import AvisError

Handler = Callable[[Request], "dict | bytes"]

#: Clients served at once; the next one gets an error line and is closed.
MAX_CONNECTIONS = 32
#: Pending connects the kernel queues before refusing (socketserver's default is 5).
BACKLOG = 128
#: A connection with no request for this long is closed [s] (idle clients cannot hold every slot).
IDLE_TIMEOUT_S = 120.0
#: A request line must be complete this long after its first byte [s] (a client trickling bytes).
LINE_TIMEOUT_S = 10.0
#: Slots beyond MAX_CONNECTIONS kept for the daemon's own user and root (a local administrator's
#: ``avis ctl`` gets in when every ordinary slot is taken).
ADMIN_SLOTS = 2


class SocketInUse(AvisError, OSError):
    """Another daemon answers on the socket path, or the path is not a socket."""


def _prepare_path(path: Path) -> None:
    if not path.exists() and not path.is_symlink():
        path.parent.mkdir(parents=True, exist_ok=True)
        return
    if not stat.S_ISSOCK(path.lstat().st_mode):
        raise SocketInUse(f"{path} exists and is not a socket; remove it or choose another --socket")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.settimeout(0.5)
        probe.connect(str(path))
    except OSError:
        path.unlink()  # a stale socket of a daemon that died
    else:
        raise SocketInUse(f"another daemon is listening on {path}")
    finally:
        probe.close()


class _Conn(socketserver.StreamRequestHandler):
    server: "_Server"

    def _lines(self):
        """Request lines, each complete within LINE_TIMEOUT_S of its first byte; the connection
        ends after IDLE_TIMEOUT_S without a request. A line longer than MAX_LINE_BYTES is yielded
        cut (the caller refuses it)."""
        sock: socket.socket = self.request
        buf = b""
        started = 0.0
        while True:
            nl = buf.find(b"\n")
            if nl >= 0:
                line, buf = buf[:nl + 1], buf[nl + 1:]
                started = time.monotonic() if buf else 0.0
                yield line
                continue
            if len(buf) > MAX_LINE_BYTES:
                yield buf[:MAX_LINE_BYTES + 1]
                return
            if buf:
                left = LINE_TIMEOUT_S - (time.monotonic() - started)
                if left <= 0:
                    self._send(error_reply(f"request line not complete within {LINE_TIMEOUT_S:g} s; closing the "
                                           "connection"))
                    return
                sock.settimeout(left)
            else:
                sock.settimeout(IDLE_TIMEOUT_S)
            try:
                chunk = sock.recv(65536)
            except socket.timeout:
                if buf:
                    continue  # the line's deadline, said above
                return  # idle: close quietly
            except OSError:
                return
            if not chunk:
                return
            if not buf:
                started = time.monotonic()
            buf += chunk

    def handle(self) -> None:
        for line in self._lines():
            if len(line) > MAX_LINE_BYTES and not line.endswith(b"\n"):
                self._send(error_reply(f"request longer than {MAX_LINE_BYTES} bytes; closing the connection"))
                return
            if not line.strip():
                if not self._send(error_reply("empty request line: send one JSON object per line")):
                    return
                continue
            try:
                req = parse_request(line)
            except ProtocolError as exc:
                reply: dict[str, Any] | bytes = error_reply(str(exc))
            else:
                try:
                    reply = self.server.handler(req)
                except Exception as exc:  # a handler bug must not kill the server
                    reply = error_reply(f"internal error: {type(exc).__name__}: {exc}")
                if req.id is not None:
                    body: dict[str, Any] = json.loads(reply) if isinstance(reply, bytes) else reply
                    reply = dict(body, id=req.id)
            if not self._send(reply):
                return

    def _send(self, reply: "dict | bytes") -> bool:
        try:
            self.wfile.write(reply if isinstance(reply, bytes) else encode(reply))
            self.wfile.flush()
            return True
        except OSError:
            return False


def _is_admin(conn: socket.socket) -> bool:
    """The peer runs as root or as the daemon's own user (SO_PEERCRED: the kernel says, the
    client cannot claim it)."""
    try:
        _pid, uid, _gid = struct.unpack("3i", conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED,
                                                               struct.calcsize("3i")))
    except (OSError, AttributeError):
        return False
    return uid in (0, os.getuid())


class _Server(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    daemon_threads = True
    allow_reuse_address = False
    request_queue_size = BACKLOG

    def __init__(self, path: str, handler: Handler, max_connections: int = MAX_CONNECTIONS) -> None:
        self.handler = handler
        self.max_connections = max_connections
        self._active = 0
        self._lock = threading.Lock()
        self.refused = 0
        super().__init__(path, _Conn)

    def process_request(self, request, client_address) -> None:
        with self._lock:
            full = self._active >= self.max_connections
            if full and self._active < self.max_connections + ADMIN_SLOTS and _is_admin(request):
                full = False
            if full:
                self.refused += 1
            else:
                self._active += 1
        if full:
            try:
                request.sendall(encode(error_reply(f"too many connections (at most {self.max_connections} at once); "
                                                   "try again later")))
            except OSError:
                pass
            self.shutdown_request(request)
            return
        super().process_request(request, client_address)

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            with self._lock:
                self._active -= 1


class ControlServer:
    """Serve ``handler`` on the Unix socket ``path``.

    Parameters
    ----------
    path : str or Path
    handler : callable
        Request -> reply dict (must contain ``ok``).
    mode : int
        Permissions of the socket file (0660: owner and group may control the table).
    """

    def __init__(self, path: str | Path, handler: Handler, mode: int = 0o660) -> None:
        self.path = Path(path)
        _prepare_path(self.path)
        old = os.umask(0o777 & ~mode)  # the socket is born with the right mode (no window)
        try:
            self._server = _Server(str(self.path), handler)
        finally:
            os.umask(old)
        os.chmod(self.path, mode)
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="avis-socket", daemon=True)

    def start(self) -> "ControlServer":
        self._thread.start()
        return self

    def close(self) -> None:
        if self._thread.is_alive():  # shutdown() of a server that never served would wait forever
            self._server.shutdown()
        self._server.server_close()
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
