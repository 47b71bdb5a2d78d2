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

from avis.client import Client
from avis.runtime.service.server import BACKLOG, MAX_CONNECTIONS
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
    # One answer for a device, a FIFO, a file too large and a missing one: the reply is no probe of
    # files the client cannot see (issue 26); the daemon's log has the exact reason.
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    big = _payload(tmp_path, "big.yaml", DEFAULT_TEXT + "#" * 300_000 + "\n")
    answers = set()
    for path in ("/dev/zero", str(fifo), str(big), str(tmp_path / "missing.yaml")):  # a FIFO: would block before
        reply = daemon.request("payload", path=path)
        assert not reply["ok"] and "cannot load this as a payload file" in reply["error"], reply
        answers.add(reply["error"].replace(path, "PATH"))
    assert len(answers) == 1, answers
    log = daemon.output()
    assert "is a device" in log and "is a FIFO" in log and "may be at most" in log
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
    with Client(daemon.socket) as c:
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
    # The mode turns passive when the fault's ramp has ended (20 ms later): wait for the ramp too,
    # or a status taken during the ramp reads the latched fault beside the old mode (CI, loaded).
    st = _wait(d, lambda s: s["fault"] is not None and s["last_ramp"] is not None, "timing fault and its ramp")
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


def _ring_files(pid: int) -> list[str]:
    """The recorder's shared ring (/dev/shm/avis-ring-*) a writer process maps, to clean up after
    it was killed (a killed writer cannot unlink it)."""
    try:
        maps = Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return []
    return sorted({line.split()[-1] for line in maps.splitlines() if "avis-ring-" in line})


@pytest.mark.parametrize("killed", ["daemon", "daemon+writer"])
def test_an_h5_archive_survives_kill_9_with_at_most_the_last_second_lost(daemon_factory, killed):
    """``avis run --record DIR --format h5`` killed with SIGKILL: the daemon alone (its writer
    process sees it and closes the file), or the daemon and its writer at once (the file is left
    open: SWMR readers read it up to its last flush, at most ``record_flush_s`` = 0.25 s old, and
    the next daemon in that folder rewrites it closed for plain HDF5 readers). Either way every
    row up to one second before the kill is there, in order, and every tool reads it."""
    from avis.cli.main import main
    from avis.recording import read_recording
    from avis.runtime.session import session_files

    d = daemon_factory("--format", "h5", "--rotate-s", "2")
    st = d.wait_ticks(9000, timeout_s=120)
    writer = st["recording"]["writer_pid"]
    assert st["recording"]["format"] == "h5"
    rings = _ring_files(writer)
    before = d.status()["tick"]
    os.kill(d.proc.pid, signal.SIGKILL)
    if killed == "daemon+writer":
        os.kill(writer, signal.SIGKILL)
    d.wait_exit(10)
    end = time.monotonic() + 10
    while Path(f"/proc/{writer}").exists() and time.monotonic() < end:  # the writer closing its file
        time.sleep(0.05)
    for ring in rings:
        Path(ring).unlink(missing_ok=True)
    files = session_files(d.record)
    assert len(files) >= 3 and all(f.suffix == ".h5" for f in files)  # 4.5 s rotated every 2 s of loop time
    segs = read_session(d.record)
    t = np.concatenate([s.meta["start_time_s"] + s.t for s in segs])
    rate = segs[0].sample_rate_hz
    seq = np.concatenate([s.column("seq") for s in segs])
    assert np.allclose(np.diff(t), 1 / rate) and t[0] == 0.0 and np.array_equal(seq, np.arange(len(seq)))
    lost_s = (before - len(t)) / rate
    print(f"kill -9 of the {killed}: {len(t)} rows on disk, status tick {before} just before: "
          f"{max(lost_s, 0.0):.3f} s lost")
    assert len(t) >= before - rate * 1.0, (len(t), before)
    if killed == "daemon":
        assert len(t) >= before  # the writer outlived the daemon and wrote all it had
    from avis.archive import needs_repair
    assert needs_repair(files[-1]) == (killed == "daemon+writer")
    # avis's readers take it as it is; a new daemon in the folder closes it for everyone else
    out = d.record.parent / "last.csv"
    assert main(["export", str(files[-1]), str(out)]) == 0
    assert read_recording(out).n_samples == segs[-1].n_samples
    d2 = daemon_factory("--format", "h5", "--record", str(d.record))  # (the last --record wins)
    d2.stop()
    if killed == "daemon+writer":
        assert "was left open by a writer that died; rewritten as a closed file" in d2.output()
    import h5py
    with h5py.File(files[-1], "r") as f:  # plain HDF5, what pandas and MATLAB use
        assert f["signals"]["t"].shape == (segs[-1].n_samples,)


def test_every_state_change_a_user_looks_for_later_is_a_log_line(tmp_path):
    """The daemon's log (under journald: with syslog priorities, ``journalctl -p warning``)
    says when recordings start and stop and why (an ad-hoc one runs beside the archive, which
    continues), each payload swap accepted or rejected with the reason, mode changes, a fault
    and its clearing."""
    tmp = tmp_path / "logs"
    tmp.mkdir()
    log = tmp / "daemon.log"
    log.touch()
    st = os.stat(log)  # the daemon's stderr is this file: it takes it for the journal
    d = DaemonProcess(tmp, "--format", "h5", config=_payload(tmp_path, "p.yaml", DEFAULT_TEXT),
                      env={"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"})
    try:
        assert d.set_mode("loop_shaping")["ok"]
        d.wait_ticks(400)
        d.signal(signal.SIGSTOP)  # a timing fault (as in test_a_stopped_loop_latches_a_timing_fault)
        time.sleep(3.5)
        d.signal(signal.SIGCONT)
        _wait(d, lambda s: s["fault"] is not None, "timing fault")
        assert d.request("fault-reset")["ok"]
        nb = tmp_path / "nb"
        start = d.request("recording", action="start", dir=str(nb))
        assert start["ok"] and start["archive"] == str(d.record), start
        bad = _payload(tmp_path, "rate.yaml", DEFAULT_TEXT + "\nruntime:\n  rate_hz: 1000\n")
        assert not d.request("payload", path=str(bad))["ok"]
        assert d.request("payload", path=str(CONFIG / "default.yaml"))["ok"]
        d.wait_ticks(200)
        stop = d.request("recording", action="stop")
        assert stop["ok"] and stop["recording"] and stop["files"], stop  # the archive still records
        archive_rows = d.status()["recording"]["rows_written"]
        assert d.request("shutdown")["ok"] and d.wait_exit(30) == 0
    finally:
        d.stop()
    text = log.read_text()
    lines = text.splitlines()

    def line(prio: int, *parts: str) -> str:
        hits = [ln for ln in lines if ln.startswith(f"<{prio}>avis: ") and all(p in ln for p in parts)]
        assert hits, (prio, parts, text[-4000:])
        return hits[0]

    line(6, "recording: archive started", str(d.record), "(h5, rotating at 64 MB)")
    line(6, "mode: passive -> loop_shaping")
    line(4, "fault: timing")
    line(6, "fault-reset: cleared timing")
    line(6, "recording: started", str(nb), "beside the archive", "(which continues)")
    line(4, "payload swap rejected", "rate.yaml", "runtime.rate_hz (2000.0 -> 1000.0) cannot change")
    line(6, "payload swap accepted: default", "default.yaml")
    line(6, "recording: stopped", str(nb), "requested over the control socket", "the archive", "continues")
    line(6, "recording: archive", "stopped: the daemon is stopping")
    assert archive_rows > 0 and "Traceback" not in text
