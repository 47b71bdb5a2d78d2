"""Nothing lost when the controller PC is busy, and recordings that have owners (issue 26),
through the real daemon (``avis run`` subprocess, wall clock, sim driver).

A writer starved by other work is reproduced exactly, not by hoping a CPU burner starves it:
the recording's writer process is stopped (SIGSTOP) for longer than the old 4 s ring held and
then continued, which is what a busy scheduler does to it, only longer.
"""
from __future__ import annotations

import os
import signal
import time

import pytest

from avis.recording import read_recording
from avis.tools.identification.context import ContextError, join_segments
from conftest import CONFIG, DaemonProcess

pytestmark = pytest.mark.hil


def _writer_pid(d: DaemonProcess, role: str) -> int:
    rec = d.status()["recording"]
    for r in rec.get("recorders") or [rec]:
        if r.get("role", "recording") == role:
            return int(r["writer_pid"])
    raise AssertionError(f"no {role} recorder in {rec}")


def _stall(pid: int, seconds: float) -> None:
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        os.kill(pid, signal.SIGCONT)


def test_a_writer_stalled_for_ten_seconds_loses_no_row_and_stops_only_its_own_recording(tmp_path):
    d = DaemonProcess(tmp_path)
    try:
        start = d.request("recording", action="start", dir=str(tmp_path / "adhoc"))
        assert start["ok"] and start["prefix"], start
        d.wait_ticks(1000)
        _stall(_writer_pid(d, "recording"), 10.0)  # 20 000 rows at 2 kHz: 5 x the old 4 s ring
        d.wait_ticks(2000)
        stop = d.request("recording", action="stop", prefix=start["prefix"])
        assert stop["ok"] and stop["dropped_rows"] == 0 and stop["drops"] == [], stop
        recs = [read_recording(f) for f in stop["files"]]
        joined = join_segments(recs)  # consecutive ticks, no gap
        assert joined.n_samples == stop["rows"] >= 20000  # the 10 s stall alone is 20 000 ticks
        # A late or repeated stop (Ctrl-C of a client) never ends the archive.
        again = d.request("recording", action="stop", prefix=start["prefix"])
        assert again["ok"] and not again["was_recording"] and "is not running" in again["note"], again
        plain = d.request("recording", action="stop")
        assert plain["ok"] and not plain["was_recording"] and plain["recording"], plain
        assert d.status()["recording"] is not None  # the archive records on
        arch = d.request("recording", action="stop", target="archive")
        assert arch["ok"] and arch["files"] and not arch["recording"], arch
        assert d.status()["recording"] is None
    finally:
        d.stop()


def test_every_drop_is_logged_with_its_ticks_and_a_gap_is_named_by_its_cause(tmp_path):
    """A ring smaller than the stall: the rows are lost, but said so in the log (once per episode,
    with the ticks), in the stop reply, in the next segment's sidecar, and join_segments names
    the cause instead of only the symptom."""
    cfg = tmp_path / "small_ring.yaml"
    cfg.write_text((CONFIG / "default.yaml").read_text() + "\nruntime:\n  record_buffer_s: 1.0\n")
    d = DaemonProcess(tmp_path, config=cfg)
    try:
        start = d.request("recording", action="start", dir=str(tmp_path / "adhoc"))
        d.wait_ticks(1000)
        _stall(_writer_pid(d, "recording"), 4.0)  # 8000 ticks against a 2000-row ring
        d.wait_ticks(2000)
        stop = d.request("recording", action="stop", prefix=start["prefix"])
        assert stop["dropped_rows"] > 1000 and len(stop["drops"]) == 1, stop
        first, last = stop["drops"][0]["first_tick"], stop["drops"][0]["last_tick"]
        assert last - first + 1 == stop["drops"][0]["rows"] == stop["dropped_rows"]
        recs = [read_recording(f) for f in stop["files"]]
        with pytest.raises(ContextError, match="rows are missing before it, the recorder dropped them"):
            join_segments(recs)
    finally:
        d.stop()
    log = d.output()
    hits = [ln for ln in log.splitlines() if "rows dropped, ticks" in ln]
    assert len(hits) == 1 and f"ticks {first}..{last}" in hits[0], log[-3000:]


def test_a_recording_target_is_checked_before_the_reply(tmp_path):
    """``--dir /proc`` answered ``{"recording": true}`` and the writer then died every 20 s;
    a root daemon created any folder it was given. Now refused at once, and nothing created."""
    from pathlib import Path

    d = DaemonProcess(tmp_path)
    try:
        for where, why in (("/proc/avis-rec", "not written under /proc"), ("/etc/avis-evil/rec", "under /etc"),
                           (str(tmp_path / "a" / "b" / "c" / "d" / "e"), "would create")):
            reply = d.request("recording", action="start", dir=where)
            assert not reply["ok"] and why in reply["error"], reply
        assert not Path("/etc/avis-evil").exists()
        st = d.status()
        running = st["recording"].get("recorders") or [st["recording"]]
        assert [r["directory"] for r in running] == [str(d.record)]  # only the archive: no dead writer behind a "true"
        ok = d.request("recording", action="start", dir=str(tmp_path / "fine"))
        assert ok["ok"] and ok["recording"]
    finally:
        d.stop()


def test_back_to_back_recording_starts_each_answer_and_keep_their_rows(tmp_path):
    """Three starts in a row (each replacing the one before) blocked > 10 s each, ended "0 rows
    in 0 files" and logged a SemLock._rebuild traceback: a writer closed before it had started.
    Now each start waits for its writer, and each replaced recording keeps what it recorded."""
    d = DaemonProcess(tmp_path)
    try:
        prefixes = []
        for k in range(3):
            t0 = time.monotonic()
            reply = d.request("recording", action="start", dir=str(tmp_path / f"r{k}"))
            assert reply["ok"] and time.monotonic() - t0 < 10.0, reply
            prefixes.append(reply["prefix"])
            d.wait_ticks(400)
        stop = d.request("recording", action="stop", prefix=prefixes[-1])
        assert stop["ok"] and stop["rows"] > 0 and stop["dropped_rows"] == 0, stop
    finally:
        d.stop()
    log = d.output()
    assert "Traceback" not in log and "SemLock" not in log, log[-3000:]
    for k in range(2):  # the replaced ones were closed with their rows
        assert any("replaced by the recording" in ln and f"r{k + 1}" in ln and " 0 rows" not in ln
                   for ln in log.splitlines()), log[-3000:]


@pytest.mark.parametrize("fmt", ["csv", "h5"])
def test_the_ticks_up_to_the_stop_are_in_the_archive(tmp_path, fmt):
    """SIGTERM: the forces ramp to zero and the loop stops; every tick it ran, the ramp included,
    is in the archive (the last row's forces are zero)."""
    import numpy as np

    from avis.runtime.session import read_session

    d = DaemonProcess(tmp_path, "--format", fmt)
    try:
        assert d.set_mode("loop_shaping")["ok"]
        before = d.wait_ticks(2000)["tick"]
        d.signal(signal.SIGTERM)
        assert d.wait_exit(30) == 0
    finally:
        d.stop()
    segs = read_session(d.record)
    last = segs[-1]
    ticks = last.meta["start_tick"] + last.n_samples
    u = np.column_stack([last[f"u{i}"] for i in range(1, 5)])
    assert ticks >= before + 40, (ticks, before)  # the 20 ms ramp (40 ticks) after the last status at least
    assert np.all(u[-1] == 0.0), u[-5:]  # the ramp reached zero, and that row was written


@pytest.fixture
def small_disk(tmp_path):
    """A 66 MiB tmpfs (root only; skipped where mounting is not permitted)."""
    import subprocess

    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=66m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {r.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_full_disk_stops_the_recording_once_and_leaves_its_rows_readable(tmp_path, small_disk):
    """On a full disk the writer respawned every 5-8 s forever, and the last CSV row was cut
    mid-line so that every tool refused the whole file. Now: one error line, no respawn, and the
    rows written before the disk filled are read (the cut last line dropped with a warning)."""
    import warnings

    from avis.runtime.session import session_files

    d = DaemonProcess(tmp_path)
    try:
        start = d.request("recording", action="start", dir=str(small_disk / "rec"))
        assert start["ok"], start
        d.wait_ticks(2000)
        free = os.statvfs(small_disk).f_bavail * os.statvfs(small_disk).f_frsize
        with open(small_disk / "filler", "wb") as fh:  # leave ~100 kB: the writer fills it within a second
            fh.write(b"\0" * max(0, free - 100_000))
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "that recording stopped" not in d.output():
            time.sleep(0.5)
        time.sleep(12.0)  # long enough for two more respawns at the old 5-8 s pace
        log = d.output()
    finally:
        d.stop()
    stopped = [ln for ln in log.splitlines() if "cannot restart the writer of" in ln]
    assert len(stopped) == 1 and "a full disk" in stopped[0], log[-3000:]
    assert "recording continues in a new session" not in log and "Traceback" not in log, log[-3000:]
    files = session_files(small_disk / "rec")
    assert files
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rows = sum(read_recording(f).n_samples for f in files if f.stat().st_size > 0
                   and f.with_suffix(".yaml").stat().st_size > 0)
    assert rows >= 1000
