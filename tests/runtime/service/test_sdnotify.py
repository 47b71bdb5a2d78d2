"""systemd notification (reload handshake) and journald log lines, on a real datagram socket."""
from __future__ import annotations

import logging
import os
import socket
import time

import pytest

from avis.runtime.service import sdnotify


@pytest.fixture
def notify_socket(tmp_path, monkeypatch):
    path = tmp_path / "notify"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(path))
    s.settimeout(2.0)
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    yield s
    s.close()


def _fields(msg: bytes) -> dict:
    return dict(line.split("=", 1) for line in msg.decode().splitlines())


def test_reloading_carries_the_monotonic_time_systemd_matches(notify_socket):
    before = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
    assert sdnotify.notify(*sdnotify.reloading("reloading /etc/avis/payload.yaml"))
    after = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
    f = _fields(notify_socket.recv(4096))
    assert f["RELOADING"] == "1" and before <= int(f["MONOTONIC_USEC"]) <= after
    assert f["STATUS"] == "reloading /etc/avis/payload.yaml"


def test_a_rejected_reload_says_so_and_stays_ready(notify_socket):
    sdnotify.notify(*sdnotify.reload_done("reload rejected, payload unchanged: mass_kg must be > 0", 22))
    f = _fields(notify_socket.recv(4096))
    assert f["READY"] == "1" and f["ERRNO"] == "22" and "rejected" in f["STATUS"]
    sdnotify.notify(*sdnotify.reload_done("reloaded default"))
    assert "ERRNO" not in _fields(notify_socket.recv(4096))


def test_daemon_reload_reports_success_and_rejection(notify_socket, tmp_path):
    """Daemon.reload's handshake with a designer double (no seconds of design)."""
    from avis.runtime.commands import CommandRejected
    from avis.runtime.service.daemon import Daemon, DaemonOptions

    d = Daemon(DaemonOptions())
    d.config_path = str(tmp_path / "p.yaml")
    d.swap = lambda path: {"payload": "default", "mode": "passive"}  # type: ignore[method-assign]
    d.reload()
    assert _fields(notify_socket.recv(4096))["RELOADING"] == "1"
    assert "reloaded default" in _fields(notify_socket.recv(4096))["STATUS"]

    def refuse(path):
        raise CommandRejected("payload not changed: p.yaml:3: key 'mass.mass_kg': must be > 0")
    d.swap = refuse  # type: ignore[method-assign]
    with pytest.raises(CommandRejected):
        d.reload()
    notify_socket.recv(4096)
    f = _fields(notify_socket.recv(4096))
    assert f["READY"] == "1" and f["ERRNO"] == "22" and "mass_kg" in f["STATUS"]


def test_journal_lines_carry_the_syslog_priority_and_no_timestamp(tmp_path, monkeypatch):
    out = open(tmp_path / "journal", "w")
    st = os.fstat(out.fileno())
    monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
    assert sdnotify.under_journald(out)
    fmt = sdnotify.log_formatter(out)
    rec = lambda lvl, msg: logging.LogRecord("avis.daemon", lvl, __file__, 1, msg, None, None)  # noqa: E731
    assert fmt.format(rec(logging.WARNING, "[tick 5] fault: saturation")) == "<4>avis: [tick 5] fault: saturation"
    assert fmt.format(rec(logging.ERROR, "control loop died")) == "<3>avis: control loop died"
    # A newline in a message is escaped (a logged name cannot forge a line, issue 26); the lines
    # of a traceback each carry the priority.
    assert fmt.format(rec(logging.INFO, "two\nlines")) == "<6>avis: two\\nlines"
    try:
        raise ValueError("boom")
    except ValueError:
        import sys

        tb = logging.LogRecord("avis.daemon", logging.ERROR, __file__, 1, "died", None, sys.exc_info())
    assert all(ln.startswith("<3>") for ln in fmt.format(tb).splitlines())
    out.close()


def test_outside_the_journal_one_timestamp_and_the_level(tmp_path, monkeypatch):
    monkeypatch.setenv("JOURNAL_STREAM", "1:2")
    with open(tmp_path / "log", "w") as out:
        assert not sdnotify.under_journald(out)
        line = sdnotify.log_formatter(out).format(logging.LogRecord("x", logging.WARNING, __file__, 1, "m", None, None))
    assert line.count(":") == 2 and line.endswith("avis WARNING m")  # HH:MM:SS once


def test_a_newline_in_a_logged_name_cannot_forge_a_line():
    import io
    import logging

    from avis.runtime.service.sdnotify import log_formatter

    out = io.StringIO()
    h = logging.StreamHandler(out)
    h.setFormatter(log_formatter(out, "avis"))
    lg = logging.getLogger("avis.test.escape")
    lg.addHandler(h)
    lg.propagate = False
    try:
        lg.warning("payload swap accepted: %s", "evil\n2026-12-25 avis ERROR forged\x1b[2J")
        try:
            raise ValueError("boom")
        except ValueError:
            lg.exception("with a traceback")
    finally:
        lg.removeHandler(h)
    lines = out.getvalue().splitlines()
    assert "evil\\n2026-12-25 avis ERROR forged\\x1b[2J" in lines[0] and "forged" not in "".join(lines[1:2])
    assert any(ln.startswith("Traceback") for ln in lines)  # a traceback keeps its lines
