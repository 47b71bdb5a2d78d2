"""The real daemon (``avis run`` subprocess, wall clock, sim driver with floor excitation):
control socket, signals, recording integrity, systemd notification."""
from __future__ import annotations

import json
import os
import signal
import socket
import stat
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from avis.runtime.service.protocol import ProtocolError, parse_request
from avis.runtime.session import join_session, read_session
from avis.client import Client

from conftest import CONFIG, DaemonProcess

pytestmark = pytest.mark.hil


@pytest.fixture(scope="module")
def shared_daemon(tmp_path_factory):
    d = DaemonProcess(tmp_path_factory.mktemp("shared"))
    yield d
    d.stop()


def test_socket_is_0660_and_status_reports_what_the_brief_asks(shared_daemon):
    mode = stat.S_IMODE(os.stat(shared_daemon.socket).st_mode)
    assert mode == 0o660
    st_ = shared_daemon.status()
    for key in ("mode", "payload", "fault", "timing", "uptime_s", "realtime", "tick", "kernels"):
        assert key in st_
    for key in ("lateness_p50_us", "lateness_p99_us", "max_lateness_us", "overruns"):
        assert key in st_["timing"]
    # the socket serves only once the loop runs, so even the first status has measured timing
    assert st_["tick"] >= 2 and st_["timing"]["lateness_p50_us"] is not None
    assert st_["realtime"]["scheduler"] == "SCHED_OTHER"  # --no-realtime, and it says so
    assert st_["realtime"]["scheduler_error"]


@pytest.mark.parametrize("line,needle", [
    (b"{not json", "malformed JSON"),
    (b"[1, 2]", "JSON object"),
    (b'{"cmd": "warp"}', "unknown command"),
    (b'{"cmd": "mode"}', "'mode' must be"),
    (b'{"cmd": "mode", "mode": "fast"}', "must be one of"),
    (b'{"cmd": "mode", "mode": "passive", "extra": 1}', "takes no arguments"),
    (b'{"cmd": "excitation", "action": "start", "kind": "random", "channels": [5], "level_N": 1}', "channels"),
    (b'{"cmd": "excitation", "action": "start", "kind": "random", "channels": [1], "level_N": true}', "level_N"),
    (b'{"cmd": "excitation", "action": "start", "kind": "sweep", "channels": [1], "level_N": 1, "f_hi_hz": 5000, '
      b'"identify": false}',
     "Nyquist"),
    (b'{"cmd": "payload", "path": "/nonexistent/x.yaml"}', "payload not changed"),
    (b'\xff\xfe', "UTF-8"),
])
def test_malformed_and_bad_requests_get_error_replies(shared_daemon, line, needle):
    with Client(shared_daemon.socket) as c:
        reply = c.send_line(line)
        assert reply["ok"] is False and needle in reply["error"], reply
        assert c.call("status")["ok"]  # the connection and the daemon carry on


def test_broken_payload_swap_changes_nothing(shared_daemon, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text((CONFIG / "default.yaml").read_text().replace("mass_kg: 19.274", "mass_kg: -3"))
    assert shared_daemon.request("mode", mode="loop_shaping")["ok"]
    reply = shared_daemon.request("payload", path=str(bad))
    assert not reply["ok"] and "bad.yaml" in reply["error"] and "mass_kg" in reply["error"]
    st_ = shared_daemon.status()
    assert st_["payload"]["payload"] == "default" and st_["mode"] == "loop_shaping" and st_["fault"] is None
    assert shared_daemon.request("mode", mode="passive")["ok"]


_json = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=False, width=32) | st.text(max_size=12),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4), max_leaves=8)
_keys = st.sampled_from(["mode", "path", "action", "kind", "channels", "level_N", "f_lo_hz", "f_hi_hz",
                         "duration_s", "period_s", "seed", "id", "dir", "zz"])
_cmds = st.sampled_from(["status", "mode", "payload", "fault-reset", "excitation", "nope", "", "STATUS"])
_requests = st.one_of(
    st.binary(min_size=1, max_size=120).filter(lambda b: b"\n" not in b and b.strip()),
    _json.map(lambda v: json.dumps(v).encode()),
    st.builds(lambda c, a: json.dumps({"cmd": c, **a}).encode(), _cmds, st.dictionaries(_keys, _json, max_size=4)),
    st.builds(lambda m: json.dumps({"cmd": "mode", "mode": m}).encode(),
              st.sampled_from(["passive", "loop_shaping", "pole_placement", "lqg", "observer", "x"])),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(line=_requests)
def test_fuzzed_requests_never_disturb_the_loop(shared_daemon, line):
    try:
        parse_request(line)
        valid = True
    except ProtocolError:
        valid = False
    with Client(shared_daemon.socket) as c:
        before = c.call("status")["status"]["tick"]
        reply = c.send_line(line)
        assert isinstance(reply, dict) and isinstance(reply.get("ok"), bool)
        if not valid:
            assert reply["ok"] is False and reply["error"]
        # Unprivileged (SCHED_OTHER) on a shared machine the loop can be descheduled for a few
        # ms, so "keeps advancing" is: it advances again within a second.
        end = time.monotonic() + 1.0
        after = c.call("status")["status"]
        while after["tick"] <= before and time.monotonic() < end:
            time.sleep(0.005)
            after = c.call("status")["status"]
    assert after["tick"] > before, "the loop stopped ticking"
    assert after["running"]


def test_sigterm_ramps_down_exits_0_and_leaves_a_complete_readable_recording(daemon_factory):
    d = daemon_factory()
    d.set_mode("loop_shaping")
    d.wait_ticks(3000)
    d.signal(signal.SIGTERM)
    assert d.wait_exit() == 0, d.output()
    out = d.output()
    assert "stopped after" in out
    ticks = int(out.split("stopped after ")[1].split()[0])
    segs = read_session(d.record)
    t, cols = join_session(segs)
    assert len(t) == ticks  # every tick is in the files: nothing lost on a clean stop
    u = np.column_stack([cols[f"u{i}"] for i in range(1, 5)])
    assert np.all(u[-1] == 0.0) and np.abs(u[:-200]).max() > 0  # it was active, then ramped to zero
    assert segs[-1].meta["controller"] == "loop_shaping", [(s.meta.get("controller"), s.meta.get("notes")) for s in segs]


def test_kill_9_loses_at_most_half_a_second_of_recording(daemon_factory):
    d = daemon_factory()
    st_ = d.wait_ticks(4000)
    writer_pid = st_["recording"]["writer_pid"]
    tick = d.status()["tick"]
    d.proc.kill()
    d.wait_exit()
    # The writer child sees its parent die, saves what the ring holds and exits: wait for it.
    end = time.monotonic() + 10
    while writer_pid and time.monotonic() < end:
        try:
            os.kill(writer_pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    t, _ = join_session(read_session(d.record))  # strict reader: every file still valid
    lost_s = (tick - len(t)) / 2000.0
    assert lost_s <= 0.5, lost_s


def test_sighup_reloads_and_a_broken_file_changes_nothing(daemon_factory, tmp_path):
    cfg = tmp_path / "payload.yaml"
    cfg.write_text((CONFIG / "default.yaml").read_text())
    d = daemon_factory(config=cfg)
    d.set_mode("loop_shaping")
    d.signal(signal.SIGHUP)
    end = time.monotonic() + 30
    while "SIGHUP: reloaded" not in d.output() and time.monotonic() < end:
        time.sleep(0.1)
    assert "SIGHUP: reloaded" in d.output()
    cfg.write_text(cfg.read_text().replace("stiffness_N_per_m: 6958", "stiffness_N_per_m: many"))
    d.signal(signal.SIGHUP)
    while "reload rejected" not in d.output() and time.monotonic() < end:
        time.sleep(0.1)
    assert "reload rejected, nothing changed" in d.output() and "payload.yaml" in d.output()
    st_ = d.status()
    assert st_["mode"] == "loop_shaping" and st_["fault"] is None and st_["running"]


def test_systemd_ready_and_watchdog_only_while_ticking(daemon_factory, tmp_path):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(30)
    try:
        d = daemon_factory(env={"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "300000"})
        got = []
        end = time.monotonic() + 20
        while time.monotonic() < end and not (any("READY=1" in g for g in got) and any("WATCHDOG=1" in g for g in got)):
            got.append(sock.recv(4096).decode())
        assert any("READY=1" in g for g in got) and any("WATCHDOG=1" in g for g in got), got
        d.signal(signal.SIGTERM)
        assert d.wait_exit() == 0
        rest = []
        sock.settimeout(0.5)
        try:
            while True:
                rest.append(sock.recv(4096).decode())
        except (TimeoutError, socket.timeout):
            pass
        assert any("STOPPING=1" in g for g in got + rest)
    finally:
        sock.close()


@pytest.mark.parametrize("kind", ["nan", "stale"])
def test_daemon_catches_a_failing_sensor_within_5_ticks_and_ramps_to_zero(daemon_factory, tmp_path, kind):
    at_s = 3.0
    cfg = tmp_path / "faulty.yaml"
    cfg.write_text((CONFIG / "default.yaml").read_text()
                   + f"\nsimulation:\n  fault:\n    kind: {kind}\n    channel: 2\n    at_s: {at_s}\n")
    d = daemon_factory(config=cfg)
    d.set_mode("loop_shaping")
    end = time.monotonic() + 60
    while d.status()["fault"] is None and time.monotonic() < end:
        time.sleep(0.05)
    fault = d.status()["fault"]
    assert fault is not None and fault["code"] in ("sensor_nonfinite", "frame_stale"), fault
    d.wait_ticks(200)
    d.signal(signal.SIGTERM)
    assert d.wait_exit() == 0
    t, cols = join_session(read_session(d.record))
    seq, flag = cols["seq"], cols["fault"]
    u = np.column_stack([cols[f"u{i}"] for i in range(1, 5)])
    first = int(np.flatnonzero(flag)[0])
    bad_seq = int(round(at_s * 2000))  # the sim plant's sample at which the sensor fails
    failing_rows = np.flatnonzero(seq >= bad_seq)
    assert failing_rows.size and first - failing_rows[0] <= 5  # rows are ticks: detected within 5
    assert np.abs(u[first - 20:first]).max() > 0  # was active
    assert np.all(u[first + 40:] == 0.0)  # 20 ms ramp = 40 ticks at 2 kHz


def test_payload_swap_over_the_socket_keeps_isolating_with_the_new_design(daemon_factory):
    from avis.tools.identification.transmissibility import measure_transmissibility, select_segments

    d = daemon_factory()
    d.set_mode("loop_shaping")
    d.wait_ticks(1000)
    reply = d.request("payload", path=str(CONFIG / "heavy_instrument.yaml"))
    assert reply["ok"] and reply["payload"] == "heavy_instrument", reply
    d.wait_ticks(12000)
    d.signal(signal.SIGTERM)
    assert d.wait_exit() == 0
    segs = read_session(d.record)
    heavy = measure_transmissibility(select_segments(segs, lambda m: m["payload"] == "heavy_instrument"
                                                     and m["runtime_mode"] == "loop_shaping"), "heavy")
    f_peak, peak_db = heavy.peak()
    # passive, the heavy payload peaks at about +16 dB near 8 Hz; the swapped-in controller removes it
    assert peak_db < 6.0, (f_peak, peak_db)
    _, cols = join_session([s for s in segs if s.meta["payload"] == "heavy_instrument"])
    assert np.abs(cols["u1"]).max() > 0.01
    # across the swap (and the whole run) no force step exceeds the slew limit
    _, allc = join_session(segs)
    u = np.column_stack([allc[f"u{i}"] for i in range(1, 5)])
    assert np.abs(np.diff(u, axis=0)).max() <= 20000.0 / 2000.0 * (1 + 1e-9)
