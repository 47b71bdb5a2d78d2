"""The recorder: interchange format, segments, rotation, overflow, and the session reader."""
from __future__ import annotations

import time

import numpy as np
import pytest

from avis.runtime.recorder import Recorder
from avis.runtime.session import join_session, read_session, session_columns, session_files

RATE = 2000.0


def _push(rec, start, n, value=0.0):
    z = np.zeros(4)
    for k in range(start, start + n):
        rec.push(k, z + value + k * 1e-3, z + 2 * k * 1e-3, z, z, 0.0, k)


WRITERS = pytest.mark.parametrize("writer", ["thread", "process"])


@WRITERS
def test_segments_have_truthful_sidecars_and_join_back_in_order(tmp_path, writer):
    rec = Recorder(tmp_path, RATE, True, {"mode": "open_loop", "payload": "default"}, prefix="s", writer=writer)
    _push(rec, 0, 300)
    rec.new_segment({"mode": "closed_loop", "controller": "loop_shaping", "payload": "default"})
    _push(rec, 300, 500)
    rec.close()
    segs = read_session(tmp_path)
    assert [s.meta["mode"] for s in segs] == ["open_loop", "closed_loop"]
    assert segs[1].meta["controller"] == "loop_shaping" and segs[1].meta["start_tick"] == 300
    assert segs[1].t[0] == 0.0 and abs(segs[1].meta["start_time_s"] - 0.15) < 1e-12
    assert list(segs[0].columns) == session_columns(True)
    t, cols = join_session(segs)
    assert np.allclose(t, np.arange(800) / RATE) and np.allclose(cols["u1"], np.arange(800) * 1e-3)
    assert np.array_equal(cols["seq"], np.arange(800))


@WRITERS
def test_rotation_by_size_keeps_every_row(tmp_path, writer):
    rec = Recorder(tmp_path, RATE, False, {"mode": "open_loop"}, prefix="r", rotate_bytes=20_000, flush_s=0.05,
                   writer=writer)
    for i in range(10):
        _push(rec, i * 200, 200)
        deadline = time.monotonic() + 5
        while rec.pending_rows and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.06)  # let the writer's flush cycle see the size (no timing asserted)
    rec.close()
    assert rec.status()["segments"] >= 3 and rec.error is None
    segs = read_session(tmp_path)
    assert len(segs) >= 3
    t, cols = join_session(segs)
    assert len(t) == 2000 and np.allclose(np.diff(t), 1 / RATE)
    assert "continued after size rotation" in segs[-1].meta["notes"]


@WRITERS
def test_a_full_ring_drops_rows_counts_them_and_starts_a_new_valid_file(tmp_path, writer):
    rec = Recorder(tmp_path, RATE, False, {"mode": "open_loop"}, prefix="o", buffer_s=0.032, start=False,
                   writer=writer)  # 64 rows
    _push(rec, 0, 64)  # the writer is not running: the ring fills up
    _push(rec, 64, 10)  # ... and these are dropped, never blocking the caller
    assert rec.dropped_rows == 10
    rec.start()
    deadline = time.monotonic() + 10
    while rec.pending_rows and time.monotonic() < deadline:
        time.sleep(0.01)
    _push(rec, 74, 5)
    rec.close()
    segs = read_session(tmp_path)  # strict reader: no file has a time gap inside
    assert rec.rows_written == 69 and len(segs) == 2
    assert "ring overflowed: 10 rows dropped" in segs[1].meta["notes"] and segs[1].meta["start_tick"] == 74
    assert "ticks 64..73" in segs[1].meta["notes"] and rec.drops == [(64, 73, 10)]
    t, _ = join_session(segs)
    assert np.allclose(t[[0, 63, 64]], np.array([0, 63, 74]) / RATE)


@WRITERS
def test_data_reach_the_file_before_close(tmp_path, writer):
    rec = Recorder(tmp_path, RATE, False, {"mode": "open_loop"}, prefix="f", flush_s=0.1, writer=writer)
    _push(rec, 0, 100)
    path = None
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        files = session_files(tmp_path)
        if files and files[0].read_text().count("\n") == 101:
            path = files[0]
            break
        time.sleep(0.02)
    assert path is not None  # flushed by the writer thread, not by close()
    rec.close()


def test_lossless_recorder_waits_for_the_writer_instead_of_dropping(tmp_path):
    # Lockstep runs (simulated clock) may outrun the writer on a starved machine; they must
    # still record every tick. A tiny ring forces the wait on every few rows.
    import numpy as np

    from avis.runtime.recorder import Recorder
    from avis.runtime.session import join_session, read_session

    rec = Recorder(tmp_path, 2000.0, True, {}, prefix="ll", buffer_s=0.005)
    rec.lossless = True
    z = np.zeros(4)
    n = 3000
    for k in range(n):
        rec.push(k, z + k, z, z, z, 0.0, k)
    rec.close()
    assert rec.dropped_rows == 0
    t, cols = join_session(read_session(tmp_path, prefix="ll"))
    assert len(t) == n and np.array_equal(cols["u1"], np.arange(n, dtype=float))


@WRITERS
def test_the_archive_format_holds_the_same_session_bit_for_bit(tmp_path, writer):
    """``fmt="h5"``: the same segments as CSV (a sidecar change starts one), each file an
    avis-archive/1 that every reader takes, values bit for bit (CSV keeps 9 digits), and a
    plain h5py read (what pandas and MATLAB's h5read see) gives the same table without avis."""
    import h5py
    rec = Recorder(tmp_path, RATE, True, {"mode": "open_loop", "payload": "default"}, prefix="a", writer=writer,
                   fmt="h5")
    z = np.zeros(4)
    rng = np.random.default_rng(5)
    u = rng.standard_normal((800, 4))
    for k in range(800):
        if k == 300:
            rec.new_segment({"mode": "closed_loop", "controller": "loop_shaping", "payload": "default"})
        rec.push(k, u[k], u[k] * np.pi, z, z, 0.0, k)
    rec.close()
    files = session_files(tmp_path)
    assert [f.name for f in files] == ["a_000.h5", "a_001.h5"] and rec.status()["format"] == "h5"
    segs = read_session(tmp_path)
    assert [s.meta["mode"] for s in segs] == ["open_loop", "closed_loop"]
    assert segs[1].meta["controller"] == "loop_shaping" and segs[1].meta["start_tick"] == 300
    t, cols = join_session(segs)
    np.testing.assert_array_equal(np.column_stack([cols[f"u{i}"] for i in range(1, 5)]), u)
    np.testing.assert_array_equal(cols["y3"], u[:, 2] * np.pi)
    with h5py.File(files[1], "r") as f:
        assert f.attrs["format"] == "avis-archive/1" and f.attrs["sample_rate_hz"] == RATE
        ds = f["signals"]["u1"]
        assert ds.compression == "gzip" and ds.shuffle and ds.chunks is not None
        table = {str(c): f["signals"][c][:] for c in f.attrs["columns"]}
    assert list(table) == session_columns(True) and len(table["t"]) == 500
    np.testing.assert_array_equal(table["u2"], u[300:, 1])
    np.testing.assert_array_equal(table["t"], np.arange(500) / RATE)
    pd = pytest.importorskip("pandas")  # not a dependency of avis; the docs' recipe where it is installed
    assert pd.DataFrame(table).shape == (500, len(table))


@pytest.mark.parametrize("fmt", ["csv", "h5"])
def test_rotation_by_time_cuts_files_of_exactly_that_length(tmp_path, fmt):
    rec = Recorder(tmp_path, RATE, False, {"mode": "open_loop", "notes": "n"}, prefix="t", rotate_s=0.1,
                   fmt=fmt, start=False)
    _push(rec, 0, 1000)  # all in the ring before the writer starts: one drain cuts every file
    rec.close()
    segs = read_session(tmp_path)
    assert [s.n_samples for s in segs] == [200] * 5
    assert [s.meta["start_tick"] for s in segs] == [0, 200, 400, 600, 800]
    assert segs[0].meta["notes"] == "n"
    assert all(s.meta["notes"] == "n (continued after time rotation)" for s in segs[1:])
    t, cols = join_session(segs)
    assert np.allclose(t, np.arange(1000) / RATE) and np.array_equal(cols["seq"], np.arange(1000))


def test_a_bad_format_or_rotation_is_refused(tmp_path):
    with pytest.raises(ValueError, match="format must be one of csv, h5, got 'mat'"):
        Recorder(tmp_path, RATE, False, {}, fmt="mat", start=False)
    with pytest.raises(ValueError, match="rotate_s must be > 0"):
        Recorder(tmp_path, RATE, False, {}, rotate_s=0.0, start=False)


def test_each_drop_episode_is_one_log_line_with_its_ticks(tmp_path, caplog):
    import logging

    rec = Recorder(tmp_path, RATE, False, {"mode": "open_loop"}, prefix="d", buffer_s=0.032, start=False)
    with caplog.at_level(logging.WARNING, logger="avis.recorder"):
        _push(rec, 0, 64)
        _push(rec, 64, 30)  # dropped: one episode of 30 rows, no log line per row
        assert not [r for r in caplog.records if "dropped" in r.getMessage()]  # said when it ends
        rec.start()
        deadline = time.monotonic() + 10
        while rec.pending_rows and time.monotonic() < deadline:
            time.sleep(0.01)
        _push(rec, 94, 2)
        _push(rec, 96, 100)  # may overflow again (the writer runs): a second episode is a second line
        rec.close()
    lines = [r.getMessage() for r in caplog.records if "rows dropped" in r.getMessage()]
    assert lines[0].endswith("(ring full; runtime.record_buffer_s)") and "30 rows dropped, ticks 64..93" in lines[0]
    assert len(lines) == len(rec.drops) and sum(n for _, _, n in rec.drops) == rec.dropped_rows


def test_a_process_writer_is_ready_before_the_recording_counts_as_started(tmp_path):
    rec = Recorder(tmp_path, RATE, False, {"mode": "open_loop"}, prefix="r", writer="process")
    try:
        assert rec.wait_ready(60.0) and rec.ready and rec.error is None
    finally:
        rec.close()
    assert Recorder(tmp_path, RATE, False, {}, prefix="t").ready  # a thread writer: at once


def test_the_default_ring_holds_a_minute():
    rec = Recorder.__init__.__defaults__  # the signature's default, as the daemon's settings
    from avis.runtime.settings import RuntimeSettings

    assert RuntimeSettings().record_buffer_s == 60.0 and 60.0 in rec
