"""The scope's history: the archive's newest rows read back, bounded, across segments."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.archive import ArchiveWriter
from avis.recording import RecordingWriter
from avis.runtime.session import session_columns
from avis.runtime.service.web_history import ArchiveSource, HistoryError, read_window

FS = 100.0
COLS = session_columns(True)


def _segment(directory, prefix, k, tick0, n, fmt="csv", fault_at=None):
    rows = np.zeros((n, len(COLS)))
    rows[:, 0] = np.arange(n) / FS
    ticks = tick0 + np.arange(n)
    rows[:, COLS.index("y1")] = ticks  # y1 = the row's tick: says which rows came back
    rows[:, COLS.index("b2")] = 2.0
    if fault_at is not None:
        rows[fault_at, COLS.index("fault")] = 1.0
    meta = {"start_time_s": tick0 / FS, "segment": k}
    path = directory / f"{prefix}_{k:03d}.{fmt}"
    if fmt == "h5":
        with ArchiveWriter(path, COLS, FS, meta) as w:
            w.write_rows(rows)
    else:
        with RecordingWriter(path, COLS, FS, meta) as w:
            w.write_rows(rows)
    return path


@pytest.mark.parametrize("fmt", ["csv", "h5"])
def test_the_newest_window_spans_segments_in_loop_time(tmp_path, fmt):
    _segment(tmp_path, "avis_x", 0, 0, 300, fmt)
    _segment(tmp_path, "avis_x", 1, 300, 250, fmt, fault_at=240)
    _segment(tmp_path, "other", 0, 0, 50, fmt)  # another session in the same folder: not read
    src = ArchiveSource.from_status({"directory": str(tmp_path), "prefix": "avis_x", "format": fmt})
    w = read_window(src, 4.0, max_points=1000)
    assert w["step"] == 1 and len(w["t"]) == 400 and w["seconds"] == pytest.approx(4.0)
    np.testing.assert_allclose(w["t"], np.arange(150, 550) / FS, atol=1e-9)  # loop time across the seam
    np.testing.assert_allclose(w["y"][0], np.arange(150, 550))
    assert set(w["b"][1]) == {2.0} and sum(w["fault"]) == 1 and len(w["files"]) == 2
    # Thinned: block means (y1 = tick, so the mean of a block is its middle), the fault kept.
    thin = read_window(src, 4.0, max_points=40)
    assert thin["step"] == 10 and len(thin["t"]) == 40
    np.testing.assert_allclose(thin["y"][0][:3], [154.5, 164.5, 174.5])
    assert sum(thin["fault"]) == 1


def test_a_line_being_written_is_left_out_and_the_status_names_the_archive(tmp_path):
    path = _segment(tmp_path, "s", 0, 0, 120)
    with open(path, "a") as fh:
        fh.write("1.2,0,0")  # a writer mid-line
    status = {"directory": "/elsewhere", "prefix": "adhoc", "format": "h5",
              "recorders": [{"role": "recording", "directory": "/elsewhere", "prefix": "adhoc"},
                            {"role": "archive", "directory": str(tmp_path), "prefix": "s", "format": "csv"}]}
    w = read_window(ArchiveSource.from_status(status), 10.0)
    assert len(w["t"]) == 120 and w["y"][0][-1] == 119
    with pytest.raises(HistoryError, match="--record"):
        ArchiveSource.from_status(None)
    with pytest.raises(HistoryError, match="no segment"):
        read_window(ArchiveSource(str(tmp_path), "none", "csv"), 1.0)
    with pytest.raises(HistoryError, match="positive"):
        read_window(ArchiveSource(str(tmp_path), "s", "csv"), float("nan"))


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 400), seconds=st.floats(0.01, 10.0), extra=st.text("0123456789.,e-", max_size=12))
def test_csv_tail_returns_exactly_the_newest_rows(tmp_path_factory, n, seconds, extra):
    d = tmp_path_factory.mktemp("h")
    path = _segment(d, "p", 0, 0, n)
    with open(path, "a") as fh:
        fh.write(extra.replace("\n", ""))  # whatever a writer had begun: never a complete line
    w = read_window(ArchiveSource(str(d), "p", "csv"), seconds, max_points=5000)
    want = min(n, int(round(seconds * FS)))
    assert w["y"][0] == list(map(float, range(n - want, n)))


def test_the_recent_ring_gives_the_newest_window_thinned_and_starts_over_with_a_new_run():
    from avis.runtime.service.web_history import TraceRing

    ring = TraceRing(200.0, seconds=10.0)  # 2000 samples

    def msg(t0, n):
        t = (t0 + np.arange(n)) / 200.0
        return {"t": t.tolist(), "y": [t.tolist()] * 4, "u": [[0.0] * n] * 4, "b": [[1.0] * n] * 4,
                "e": [[0.0] * n] * 4, "fault": [0] * (n - 1) + [1]}  # no "g": no geometry yet

    for k in range(75):  # 15 s of 40-sample messages: the ring wraps
        ring.add(msg(40 * k, 40))
    w = ring.window(5.0, max_points=5000)
    assert len(w["t"]) in (1000, 1001) and w["t"][-1] == pytest.approx(2999 / 200) and w["backlog"]
    assert w["y"][2] == w["t"] and set(w["b"][0]) == {1.0} and set(w["g"][0]) == {0.0}
    thin = ring.window(100.0, max_points=100)  # all it holds (10 s), every 20th, the newest kept
    assert len(thin["t"]) == 100 and thin["step"] == 20 and thin["t"][-1] == w["t"][-1] and thin["fault"][-1] == 1
    ring.add(msg(0, 40))  # loop time went back: a new daemon run
    assert len(ring.window(100.0)["t"]) == 40
