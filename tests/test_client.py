"""avis.Client without a daemon: the typed status, the default socket, the lazy export
(the client against a running daemon: hil_tests/test_runtime_web.py)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import avis
from avis import client
from avis.runtime.service.web_app import _sse


def test_import_avis_stays_cheap():
    code = "import sys, avis; print(int('avis.client' in sys.modules), int('numpy' in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["0", "0"]
    assert avis.Client is client.Client and avis.Status is client.Status
    with pytest.raises(AttributeError):
        avis.NoSuchThing  # noqa: B018


def test_status_from_a_daemon_reply():
    st = client.Status.from_dict({
        "tick": 10, "loop_time_s": 0.005, "mode": "passive", "rate_hz": 2000.0, "uptime_s": 1.0,
        "payload": {"payload": "default", "config": "/etc/avis/payload.yaml", "modes": ["passive", "observer"]},
        "fault": {"code": "link", "message": "CRC", "tick": 9, "t_s": 0.0045, "channel": None},
        "forces_N": [0, 0, 0, 0], "timing": {"overruns": 1, "skipped_slots": 2, "lateness_p50_us": None},
        "events": [{"n": 1, "tick": 9, "t_s": 0.0045, "kind": "fault", "message": "link: CRC"}],
        "web": {"urls": {"web": "http://127.0.0.1:8765/"}}})
    assert st.fault == client.Fault("link", "CRC", 9, 0.0045, None)
    assert st.timing.overruns == 1 and st.timing.lateness_p50_us is None
    assert st.modes == ("passive", "observer") and st.web_url == "http://127.0.0.1:8765/"
    assert st.events[0].kind == "fault"
    with pytest.raises(AttributeError):
        st.mode = "observer"  # type: ignore[misc]  # frozen


def test_default_socket_order(monkeypatch, tmp_path):
    monkeypatch.delenv("RUNTIME_DIRECTORY", raising=False)
    monkeypatch.setenv("AVIS_SOCKET", str(tmp_path / "a.sock"))
    assert client.default_socket_path() == tmp_path / "a.sock"
    monkeypatch.delenv("AVIS_SOCKET")
    monkeypatch.setattr(client, "SYSTEM_SOCKET", tmp_path / "system.sock")
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "xdg"))
    assert client.default_socket_path() == tmp_path / "xdg" / "avis.sock"
    (tmp_path / "system.sock").touch()
    assert client.default_socket_path() == tmp_path / "system.sock"  # the system service wins
    monkeypatch.setenv("RUNTIME_DIRECTORY", str(tmp_path / "rt"))  # systemd's, in the service's daemon
    assert client.default_socket_path() == tmp_path / "rt" / "avis.sock"
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    monkeypatch.delenv("RUNTIME_DIRECTORY")
    (tmp_path / "system.sock").unlink()
    assert client.default_socket_path() == Path(f"/tmp/avis-{os.getuid()}.sock")


def test_one_socket_rule_for_the_daemon_and_every_client(monkeypatch):
    """The daemon's default listening path and every client's default come from one function."""
    import avis.cli.ctl as ctl
    import avis.cli.run as run

    assert run.default_socket_path is ctl.default_socket_path is client.default_socket_path
    monkeypatch.delenv("AVIS_SOCKET", raising=False)
    monkeypatch.setenv("RUNTIME_DIRECTORY", "/run/avis")  # what systemd sets from RuntimeDirectory=avis
    assert client.default_socket_path() == client.SYSTEM_SOCKET


#: Files that may open a Unix socket: the client itself, the server that listens, and systemd's
#: notification datagram (sd_notify), which is not the control socket.
NOT_CONTROL_CLIENTS = {"avis/client.py", "runtime/service/server.py", "runtime/service/sdnotify.py"}


def test_no_second_client_of_the_socket():
    """avis.Client is the one client: nothing else in the package opens the control socket."""
    import ast

    root = Path(avis.__file__).resolve().parent.parent
    offenders = []
    for top in ("avis", "runtime", "tools", "drivers", "controllers", "config", "plant"):
        for path in (root / top).rglob("*.py"):
            if str(path.relative_to(root)) in NOT_CONTROL_CLIENTS:
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Attribute) and node.attr == "AF_UNIX":
                    offenders.append(f"{path.relative_to(root)}:{node.lineno}")
    assert not offenders, offenders


def test_an_absent_daemon_is_a_clear_error(tmp_path):
    with pytest.raises(client.DaemonError, match="cannot reach the daemon at"):
        client.Client(tmp_path / "nothing.sock")


_event_names = st.text(st.characters(min_codepoint=33, max_codepoint=126, exclude_characters=":"), min_size=1,
                       max_size=12)
_json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False)
                            | st.text(max_size=20), lambda c: st.lists(c, max_size=4)
                            | st.dictionaries(st.text(max_size=6), c, max_size=4), max_leaves=20)


@settings(deadline=None)
@given(st.lists(st.tuples(_event_names, _json_values), max_size=8))
def test_the_stream_parser_reads_back_what_the_web_process_sends(events):
    """Events written by the web process's encoder, with keep-alive comments between them,
    come back exactly."""
    wire = b": keep-alive\n\n".join(_sse(name, data) for name, data in events)
    lines = wire.splitlines(keepends=True)
    got = [(name, json.loads(data)) for name, data in client.parse_sse(lines)]
    assert got == [(name, json.loads(json.dumps(data))) for name, data in events]


def test_multi_line_data_and_defaults():
    got = list(client.parse_sse(["data: a\n", "data:b\r\n", "\n", "event: x\n", "\n", "id: 3\n", "data: c\n", "\n"]))
    assert got == [("message", "a\nb"), ("message", "c")]


class _Capture(client.Client):
    """A client that records what it would send (no daemon)."""

    def __init__(self) -> None:  # no socket
        self.sent: list[tuple[str, dict]] = []

    def request(self, cmd, **args):  # type: ignore[override]
        self.sent.append((cmd, args))
        return {}


@pytest.mark.parametrize("kwargs, needle", [
    ({"level_N": -1.0}, "'level_N' must be > 0"),
    ({"channels": (5,)}, "channels[]"),
    ({"channels": (1, 1)}, "twice"),
    ({"level_N": float("nan")}, "finite"),
    ({"seed": 1.5}, "'seed' must be an integer"),
    ({"duration_s": 0.0}, "'duration_s' must be > 0"),
])
def test_the_client_refuses_by_the_daemons_rules_before_sending(kwargs, needle):
    from avis.request_rules import RequestError

    c = _Capture()
    with pytest.raises(RequestError) as exc:
        c.start_excitation("random", **kwargs)
    assert needle in str(exc.value)
    assert c.sent == []  # nothing reached the socket


def test_the_docs_client_example_is_accepted_by_the_daemons_parser():
    """docs/runtime.md's start_excitation call, as written, passes the client's rules and the
    daemon's full parse (the spec's identification check included): it was refused before."""
    import re

    from avis.runtime.service.protocol import parse_request

    text = (Path(__file__).resolve().parents[1] / "docs" / "runtime.md").read_text()
    call = re.search(r"table\.(start_excitation\(.*\))\n", text).group(1)
    c = _Capture()
    eval("c." + call, {"c": c})
    (cmd, args), = c.sent
    req = parse_request(json.dumps({"cmd": cmd, "action": "start", **{k: v for k, v in args.items() if k != "action"}}))
    assert req.args["spec"].identify and req.args["spec"].duration_s == 60


def test_numpy_numbers_go_out_as_json_numbers():
    import numpy as np

    c = _Capture()
    c.start_excitation("random", channels=np.arange(1, 5), level_N=np.float32(0.5), duration_s=np.int64(60))
    (_, args), = c.sent
    assert args["channels"] == [1, 2, 3, 4] and type(args["channels"][0]) is int
    assert type(args["level_N"]) is float and args["duration_s"] == 60
    json.dumps(args)


def test_stream_over_a_unix_socket_web_address(tmp_path):
    """``unix:PATH`` web addresses: the HTTP connection (built when a stream is opened, so that
    importing the client costs no http.client) talks to the socket and reads the events."""
    import socket
    import threading

    from avis.client import _unix_http_connection, parse_sse

    path = str(tmp_path / "web.sock")
    srv = socket.socket(socket.AF_UNIX)
    srv.bind(path)
    srv.listen(1)
    got = []

    def serve() -> None:
        c, _ = srv.accept()
        got.append(c.recv(4096))
        c.sendall(b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\n\r\nevent: status\ndata: {\"a\": 1}\n\n")
        c.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    conn = _unix_http_connection(path, 5.0)
    try:
        conn.request("GET", "/api/stream", headers={"Accept": "text/event-stream"})
        resp = conn.getresponse()
        assert resp.status == 200 and list(parse_sse(resp)) == [("status", '{"a": 1}')]
    finally:
        conn.close()
        srv.close()
    t.join(5)
    assert got and got[0].startswith(b"GET /api/stream ")
