"""The control socket's server against misbehaving clients (issue 26): idle and trickling
connections are closed, an administrator always gets in, an empty line is answered, control
characters are refused with a clear error. In-process server, short timeouts."""
from __future__ import annotations

import json
import socket
import time

import pytest

from avis.client import Client
from avis.runtime.service import server as srv


@pytest.fixture
def control(tmp_path, monkeypatch):
    monkeypatch.setattr(srv, "IDLE_TIMEOUT_S", 1.0)
    monkeypatch.setattr(srv, "LINE_TIMEOUT_S", 0.5)
    seen = []

    def handler(req):
        seen.append(req)
        return {"ok": True, "cmd": req.cmd}

    s = srv.ControlServer(tmp_path / "c.sock", handler).start()
    s.seen = seen
    yield s
    s.close()


def _raw(path) -> socket.socket:
    c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    c.settimeout(5.0)
    c.connect(str(path))
    return c


def test_an_idle_connection_is_closed(control):
    c = _raw(control.path)
    t0 = time.monotonic()
    assert c.recv(100) == b""  # closed by the server, without a request
    assert 0.8 < time.monotonic() - t0 < 4.0


def test_a_trickled_line_is_refused_and_closed(control):
    c = _raw(control.path)
    c.sendall(b'{"cmd": "sta')
    reply = c.makefile("rb").readline()
    assert b"not complete within 0.5 s" in reply


def test_an_empty_line_is_answered_and_the_connection_goes_on(control):
    with Client(control.path) as cl:
        assert "empty request line" in cl.send_line(b"   ")["error"]
        assert cl.call("status")["ok"]


@pytest.mark.parametrize("path", ["/tmp/a\x00b.yaml", "evil\nINFO forged", "x\x1b[2J"])
def test_control_characters_are_refused_by_name(control, path):
    with Client(control.path) as cl:
        reply = cl.call("payload", path=path)
    assert not reply["ok"] and "'path' must not contain control characters" in reply["error"]
    assert not control.seen  # never reached the handler


def test_an_administrator_gets_in_when_every_slot_is_taken(control, monkeypatch):
    monkeypatch.setattr(control._server, "max_connections", 3)
    held = [_raw(control.path) for _ in range(3)]
    for c in held:
        c.sendall(b'{"cmd": "status"}\n')
        c.makefile("rb").readline()
    # This process is the daemon's own user: the reserved slot takes it.
    with Client(control.path) as cl:
        assert cl.call("status")["ok"]
    monkeypatch.setattr(srv, "_is_admin", lambda conn: False)
    extra = _raw(control.path)
    assert b"too many connections" in extra.makefile("rb").readline()
    for c in held:
        c.close()


def test_the_idle_slot_is_freed_for_others(control, monkeypatch):
    monkeypatch.setattr(control._server, "max_connections", 2)
    monkeypatch.setattr(srv, "_is_admin", lambda conn: False)
    idle = [_raw(control.path) for _ in range(2)]
    time.sleep(1.5)  # both closed by the idle timeout
    with Client(control.path) as cl:
        assert json.loads(json.dumps(cl.call("status")))["ok"]
    for c in idle:
        c.close()
