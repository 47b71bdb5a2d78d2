"""The HDF5 archive: CSV -> archive -> CSV keeps the exact text, every reader takes it, bad
archives are refused by name, and a writer killed with SIGKILL leaves a readable file that
holds everything up to its last flush."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from avis.archive import ArchiveError, ArchiveWriter, read_archive_header
from avis.cli.main import main
from avis.recording import RecordingError, iter_chunks, read_recording, write_recording

_settings = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@_settings
@given(n=st.integers(1, 300), ncol=st.integers(1, 6), rate=st.sampled_from([610.3515625, 1000.0, 2000.0]),
       data=st.data())
def test_csv_archive_csv_keeps_the_exact_text_property(tmp_path_factory, n, ncol, rate, data):
    values = data.draw(st.lists(st.floats(-1e9, 1e9, allow_nan=False, allow_subnormal=False), min_size=n * ncol,
                                max_size=n * ncol))
    cols = ["t"] + [f"c{j}" for j in range(ncol)]
    full = np.column_stack([np.arange(n) / rate, np.array(values).reshape(n, ncol)])
    d = tmp_path_factory.mktemp("ar")
    csv = write_recording(d / "a.csv", cols, full, rate, {"payload": "default", "notes": "x"})
    assert main(["export", str(csv), str(d / "a.h5")]) == 0
    assert main(["export", str(d / "a.h5"), str(d / "b.csv")]) == 0
    assert (d / "b.csv").read_text() == csv.read_text()
    rec, arc = read_recording(csv), read_recording(d / "a.h5")
    assert arc.columns == rec.columns and arc.meta["payload"] == "default"
    np.testing.assert_array_equal(arc.data, rec.data)


def test_blocks_and_header_of_an_archive(tmp_path):
    cols = ["t", "u1", "y1"]
    data = np.column_stack([np.arange(10_000) / 1000.0, np.sin(np.arange(10_000)), np.cos(np.arange(10_000))])
    with ArchiveWriter(tmp_path / "r.h5", cols, 1000.0, {"mode": "closed_loop"}) as w:
        w.write_rows(data[:3000])
        w.write_rows(data[3000:])
    columns, meta, n = read_archive_header(tmp_path / "r.h5")
    assert columns == tuple(cols) and n == 10_000 and meta["mode"] == "closed_loop"
    blocks = [b for _, b in iter_chunks(tmp_path / "r.h5", chunk_rows=4096)]
    np.testing.assert_array_equal(np.concatenate(blocks), data)
    assert tmp_path.joinpath("r.h5").stat().st_size < 0.6 * data.nbytes  # compressed


def test_bad_archives_are_refused_by_name(tmp_path):
    p = tmp_path / "bad.h5"
    p.write_bytes(b"not hdf5 at all")
    with pytest.raises(RecordingError, match="bad.h5: cannot read as HDF5"):
        read_recording(p)
    with h5py.File(p, "w") as f:
        f.attrs["format"] = "something/1"
    with pytest.raises(ArchiveError, match="attribute 'format' must be avis-archive/1"):
        read_recording(p)
    with ArchiveWriter(p, ["t", "y1"], 100.0) as w:
        w.write_rows(np.column_stack([np.arange(5) / 100.0, np.ones(5)]))
    with h5py.File(p, "a") as f:
        f["signals"]["t"][3] = 0.0
    with pytest.raises(ArchiveError, match="dataset 'signals/t'.*not strictly increasing"):
        read_recording(p)


_KILLED_WRITER = """
import sys, time, numpy as np
from avis.archive import ArchiveWriter
w = ArchiveWriter(sys.argv[1], ["t", "y1", "y2"], 2000.0)
n = 0
while True:
    block = np.column_stack([(n + np.arange(500)) / 2000.0, np.ones(500), np.zeros(500)])
    w.write_rows(block)
    n += 500
    if n % 1000 == 0:
        w.flush()
        print(n, flush=True)
    time.sleep(0.01)
"""


def test_a_writer_killed_with_sigkill_leaves_everything_up_to_its_last_flush(tmp_path):
    path = tmp_path / "k.h5"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    flushed = 0
    try:
        while flushed < 20_000:
            line = proc.stdout.readline()
            assert line, "the writer stopped on its own"
            flushed = int(line)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    rec = read_recording(path)
    assert rec.n_samples >= flushed
    assert np.allclose(np.diff(rec.t), 1 / 2000.0)


def test_an_archive_left_open_by_a_killed_writer_is_repaired_for_plain_hdf5_readers(tmp_path):
    """SWMR readers (avis's) read a killed writer's file; a plain h5py.File, MATLAB's h5read,
    refuse it until it is closed: repair() rewrites it closed, with every flushed sample."""
    from avis.archive import needs_repair, repair

    path = tmp_path / "k.h5"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    flushed = 0
    try:
        while flushed < 5_000:
            flushed = int(proc.stdout.readline())
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    before = read_recording(path)
    assert needs_repair(path)
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")
    assert repair(path) == before.n_samples >= flushed
    assert not needs_repair(path) and not (tmp_path / "k.h5.repair").exists()
    with h5py.File(path, "r") as f:  # plain, no SWMR
        np.testing.assert_array_equal(f["signals"]["t"][:], before.t)
    np.testing.assert_array_equal(read_recording(path).data, before.data)


@_settings
@given(blocks=st.lists(st.integers(0, 300), min_size=1, max_size=12), chunk=st.integers(1, 97), data=st.data())
def test_whole_chunk_writing_keeps_every_row_exactly_property(tmp_path_factory, blocks, chunk, data):
    """``whole_chunks``: whatever the block sizes, the datasets hold only whole chunks until
    close, and the file then holds every row bit for bit."""
    n = sum(blocks)
    values = np.array(data.draw(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=n, max_size=n)))
    rows = np.column_stack([np.arange(n) / 100.0, values])
    path = tmp_path_factory.mktemp("wc") / "w.h5"
    w = ArchiveWriter(path, ["t", "y1"], 100.0, chunk_samples=chunk, whole_chunks=True)
    at = 0
    for b in blocks:
        w.write_rows(rows[at:at + b])
        at += b
        w.flush()
        assert w.rows_written == at and w.rows_pending == at % chunk
        assert read_archive_header(path)[2] == at - at % chunk
    w.close()
    if n:
        np.testing.assert_array_equal(read_recording(path).data, rows)
    else:
        assert read_archive_header(path)[2] == 0


def test_columns_cut_at_different_samples_read_as_the_rows_every_column_holds(tmp_path):
    """A writer killed between resizing one column and the next (CI: kill -9 of daemon and writer
    together left [500, 1000]) is read up to the samples all columns hold, with a warning."""
    path = tmp_path / "cut.h5"
    cols = ["t", "y1", "y2"]
    n = 1000
    with ArchiveWriter(path, cols, 1000.0, {"mode": "passive"}) as w:
        w.write_rows(np.column_stack([np.arange(n) / 1000.0, np.sin(np.arange(n)), np.cos(np.arange(n))]))
    with h5py.File(path, "r+") as f:
        f["signals"]["y2"].resize((500,))  # as a writer stopped after resizing only some columns
    with pytest.warns(UserWarning, match=r"different samples \[500, 1000\].*reading the 500 samples"):
        rec = read_recording(path)
    assert rec.n_samples == 500
    np.testing.assert_array_equal(rec.column("y1"), np.sin(np.arange(500)))
    np.testing.assert_array_equal(rec.column("y2"), np.cos(np.arange(500)))
