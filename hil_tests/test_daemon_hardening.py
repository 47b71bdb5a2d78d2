"""Issue 12's failures, each reproduced against the real daemon (``avis run`` subprocess, wall
clock) and shown fixed: unbounded payload files, unbounded safety settings, file contents in
error replies, request parsing, the connection limit, the recorder's writer, the timing
watchdog, the fault ramp with a dead link, one clock for faults, events and recordings."""
from __future__ import annotations

import json
import os
import signal
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from avis.runtime.service.server import BACKLOG, MAX_CONNECTIONS, ControlClient
from avis.runtime.session import read_session

from conftest import CONFIG, DaemonProcess
from test_can_hil import Hil, hil_payload

pytestmark = pytest.mark.hil

DEFAULT_TEXT = (CONFIG / "default.yaml").read_text()


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    d = DaemonProcess(tmp_path_factory.mktemp("hardening"))
    yield d
    d.stop()


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def _payload(tmp: Path, name: str, text: str) -> Path:
    path = tmp / name
    path.write_text(text)
    return path


def _with(old: str, new: str) -> str:
    assert old in DEFAULT_TEXT
    return DEFAULT_TEXT.replace(old, new, 1)


def test_payloads_with_no_end_are_refused_and_the_next_swap_works(daemon, tmp_path):
    rss0 = _rss_mib(daemon.proc.pid)
    reply = daemon.request("payload", path="/dev/zero")
    assert not reply["ok"] and "is a device" in reply["error"], reply
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    reply = daemon.request("payload", path=str(fifo))  # no writer: would block forever before
    assert not reply["ok"] and "is a FIFO" in reply["error"], reply
    big = _payload(tmp_path, "big.yaml", DEFAULT_TEXT + "#" * 300_000 + "\n")
    assert "may be at most" in daemon.request("payload", path=str(big))["error"]
    assert _rss_mib(daemon.proc.pid) < rss0 + 50  # /dev/zero grew the daemon 0.5 GB/s before
    reply = daemon.request("payload", path=str(CONFIG / "default.yaml"))
    assert reply["ok"], reply  # not "a payload swap is already in progress"


def test_error_replies_never_quote_the_file(daemon, tmp_path):
    secret = _payload(tmp_path, "secret.yaml", "SECRET-TOKEN-4711: do not show\n")
    os.chmod(secret, 0o600)
    reply = daemon.request("payload", path=str(secret))
    assert not reply["ok"] and "SECRET" not in reply["error"] and "4711" not in reply["error"], reply
    assert "a key the payload schema does not know" in reply["error"]
    reply = daemon.request("payload", path="/etc/passwd")
    assert not reply["ok"] and "root" not in reply["error"], reply
    typo = _payload(tmp_path, "typo.yaml", _with("mass_kg: 19.274", "mass_kg: heavy-secret"))
    reply = daemon.request("payload", path=str(typo))
    assert "key 'mass.mass_kg': must be a number" in reply["error"] and "heavy-secret" not in reply["error"]


@pytest.mark.parametrize("text,key", [
    (DEFAULT_TEXT + "supervisor:\n  ramp_time_s: 1.0e6\n", "supervisor.ramp_time_s': must be <= 0.2"),
    (DEFAULT_TEXT + "supervisor:\n  saturation_time_s: 1000\n", "supervisor.saturation_time_s': must be <="),
    (DEFAULT_TEXT + "supervisor:\n  growth_window_s: 100\n", "supervisor.growth_window_s': must be <="),
    (DEFAULT_TEXT + "supervisor:\n  twist_limit_m_per_s2: 1e9\n", "supervisor.twist_limit_m_per_s2': must be <="),
    (DEFAULT_TEXT + "supervisor:\n  freeze_ticks: 0\n", "supervisor.freeze_ticks': must be >= 2"),
    (_with("force_limit_N: 20", "force_limit_N: 1e300"), "actuators.force_limit_N': must be <= 100"),
    (_with("mass_kg: 19.274", "mass_kg: 19:30"), "mass.mass_kg': must be a number"),
    (_with("mass_kg: 19.274", "mass_kg: " + "9" * 5000), "mass.mass_kg': is not a usable value"),
    (DEFAULT_TEXT + "deep: " + "[" * 10000 + "]" * 10000 + "\n", "nests deeper than"),
], ids=["ramp", "saturation", "growth", "twist", "freeze", "force", "sexagesimal", "digits", "deep"])
def test_unsafe_or_unreadable_settings_are_refused_in_a_live_swap(daemon, tmp_path, text, key):
    reply = daemon.request("payload", path=str(_payload(tmp_path, "p.yaml", text)))
    assert not reply["ok"] and key in reply["error"], reply
    assert daemon.status()["payload"]["ramp_time_s"] <= 0.2


def test_runtime_settings_in_a_swap_are_refused_with_the_reason(daemon, tmp_path):
    path = _payload(tmp_path, "rate.yaml", DEFAULT_TEXT + "\nruntime:\n  rate_hz: 1000\n")
    reply = daemon.request("payload", path=str(path))
    assert not reply["ok"] and "runtime.rate_hz (2000.0 -> 1000.0) cannot change" in reply["error"], reply
    same = _payload(tmp_path, "same.yaml", DEFAULT_TEXT + "\nruntime:\n  rate_hz: 2000\n")
    assert daemon.request("payload", path=str(same))["ok"]


def test_requests_that_broke_the_parser_get_error_replies_on_a_live_connection(daemon):
    with ControlClient(daemon.socket) as c:
        reply = c.send_line(b'{"cmd":"status","cmd":"shutdown"}')
        assert not reply["ok"] and "appears twice" in reply["error"]
        reply = c.send_line(b'{"cmd":"status","id":' + b"9" * 5000 + b"}")
        assert not reply["ok"] and "number longer than" in reply["error"]
        reply = c.send_line(b'{"cmd":"payload","path":"' + b"x" * 10_000 + b'"}')
        assert not reply["ok"] and "longer than" in reply["error"]
    assert daemon.proc.poll() is None and daemon.request("status")["ok"]
    assert "Traceback" not in daemon.output()


def test_a_burst_of_connects_is_queued_and_the_limit_is_said(daemon):
    held = [socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) for _ in range(60)]
    try:
        for s in held:  # 60 at once: more than the old backlog of 5, fewer than BACKLOG
            s.settimeout(10)
            s.connect(str(daemon.socket))
        replies = []
        for s in held:
            s.sendall(b'{"cmd":"status"}\n')
        for s in held:
            replies.append(json.loads(s.makefile().readline()))
    finally:
        for s in held:
            s.close()
    ok = sum(r["ok"] for r in replies)
    refused = [r for r in replies if not r["ok"]]
    assert ok >= MAX_CONNECTIONS and BACKLOG > 60
    assert all("too many connections" in r["error"] for r in refused), refused[:2]
    assert daemon.request("status")["ok"]


def test_the_fault_clock_is_the_event_and_recording_clock(daemon_factory, tmp_path):
    """A fault's t_s, its event's and the recording's time of the same tick agree (they were
    10.787 s against 6.000 s: the fault used the wall clock since start, the others loop time)."""
    # (the timing watchdog relaxed: this test is about the clock, on a VM whose load may take
    # half of the loop's slots)
    cfg = _payload(tmp_path, "nan.yaml", DEFAULT_TEXT + "simulation:\n  fault:\n    kind: nan\n    channel: 2\n"
                   "    at_s: 3.0\nsupervisor:\n  timing_fault_fraction: 0.9\n")
    d = daemon_factory(config=cfg)
    assert d.set_mode("loop_shaping")["ok"]
    st = _wait(d, lambda s: s["fault"] is not None and s["last_ramp"] is not None, "fault and ramp")
    f = st["fault"]
    assert f["code"] == "sensor_nonfinite" and f["channel"] == 2, f
    rate = st["rate_hz"]
    assert f["t_s"] == pytest.approx(f["tick"] / rate, abs=1e-9)
    ev = [e for e in st["events"] if e["kind"] == "fault"][-1]
    assert ev["tick"] == f["tick"] and ev["t_s"] == pytest.approx(f["t_s"])
    ramp = st["last_ramp"]
    assert ramp["took_s"] <= ramp["limit_s"] + 0.005, ramp  # wall seconds, on a loaded VM
    d.request("recording", action="stop")
    segs = read_session(d.record)
    faulted = [s for s in segs if s.column("fault").any()]
    first = faulted[0]
    k = int(np.argmax(first.column("fault") > 0))
    assert first.meta["start_time_s"] + first.t[k] == pytest.approx(f["t_s"], abs=1.5 / rate)


def test_shutdown_and_sigterm_end_a_ramp_at_once(daemon_factory):
    for how in ("socket", "signal"):
        d = daemon_factory()
        assert d.set_mode("loop_shaping")["ok"]
        d.wait_ticks(400)
        t0 = time.monotonic()
        if how == "socket":
            assert d.request("shutdown")["ok"]
        else:
            d.signal(signal.SIGTERM)
        assert d.wait_exit(30) == 0
        assert time.monotonic() - t0 < 10.0, how  # it used to hang until kill -9 with a long ramp


def test_a_killed_recorder_writer_is_reported_and_recording_resumes(daemon_factory):
    d = daemon_factory()
    d.wait_ticks(1000)
    pid = d.status()["recording"]["writer_pid"]
    os.kill(pid, signal.SIGKILL)
    st = _wait(d, lambda s: s.get("writer_restarts", 0) >= 1 and s["recording"]["rows_written"] > 2000,
               "a new writer")
    assert st["recording"]["writer_pid"] != pid and st["recording"]["error"] is None
    events = [e for e in st["events"] if e["kind"] == "recorder"]
    assert events and f"writer process {pid} died" in events[0]["message"]
    notes = [s.meta.get("notes", "") for s in read_session(d.record)]
    assert any("were not recorded" in n and "died" in n for n in notes), notes
    assert f"writer process {pid} died" in d.output()


def test_a_stopped_loop_latches_a_timing_fault(daemon_factory):
    d = daemon_factory()
    assert d.set_mode("loop_shaping")["ok"]
    d.wait_ticks(400)
    d.signal(signal.SIGSTOP)  # every slot lost for 3.5 s: 70 % of the 5 s window (limit 60 %)
    time.sleep(3.5)
    d.signal(signal.SIGCONT)
    st = _wait(d, lambda s: s["fault"] is not None, "timing fault")
    assert st["fault"]["code"] == "timing" and "slots skipped" in st["fault"]["message"], st["fault"]
    assert st["mode"] == "passive"


@pytest.mark.parametrize("bus,rate_hz,mode", [("serial", None, "loop_shaping"), ("can", 500.0, "lqg")],
                         ids=["serial-2kHz", "can-500Hz"])
def test_a_dead_link_reaches_zero_force_within_the_ramp(tmp_path, bus, rate_hz, mode):
    """kill -9 of the emulator: the fault is seen within the stale ticks (each waits the read
    timeout) and the forces are at zero within the ramp time after it, not 40 timeouts later
    (classic CAN runs at 500 Hz: 2 kHz needs CAN FD, README's bus budget)."""
    hil = Hil(tmp_path, bus, config=hil_payload(tmp_path, rate_hz))
    try:
        assert hil.request("mode", mode=mode)["ok"]
        st = hil.wait_ticks(1000)
        if st["fault"] is not None:  # a loaded VM can fault the pty link on its own: start clean
            assert hil.request("fault-reset")["ok"] and hil.request("mode", mode=mode)["ok"]
            hil.wait_ticks(100)
        dead, hil.emulator = hil.emulator, None  # (Hil's waits would take its exit for an error)
        dead.kill()
        dead.wait(10)
        st = hil.wait_status(lambda s: s["last_ramp"] is not None, 30, "forces at zero")
        assert st["fault"]["code"] in ("frame_stale", "driver_write", "link", "sequence"), st["fault"]
        assert st["last_ramp"]["took_s"] <= st["last_ramp"]["limit_s"] + 0.01, st["last_ramp"]
        assert st["forces_N"] == [0.0, 0.0, 0.0, 0.0]
    finally:
        hil.close()


def _wait(d: DaemonProcess, pred, what: str, timeout_s: float = 60.0) -> dict:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        st = d.status()
        if pred(st):
            return st
        time.sleep(0.05)
    raise AssertionError(f"{what}: not within {timeout_s} s; {d.output()[-2000:]}")
