"""Offline readers against hostile files (issue 26): a link to /dev/zero, a FIFO, a million
columns, a sidecar nested 5000 deep, an endless line, HDF5 links to elsewhere and a truncated
archive. Each is refused with a clear error (exit 2, the file named) within seconds and bounded
memory, through the real command line too."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.recording import (MAX_COLUMNS, MAX_LINE_CHARS, RecordingError, read_header, read_meta, read_recording,
                            write_recording)

SIDECAR = "format: avis-recording/1\nsample_rate_hz: 1000\n"


def _avis(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "avis", *args], capture_output=True, text=True, timeout=timeout_s)


def _rec(tmp: Path, name: str = "r") -> Path:
    p = tmp / f"{name}.csv"
    t = np.arange(200) / 1000.0
    write_recording(p, ["t", "u1", "y1"], np.column_stack([t, np.sin(t), np.cos(t)]), 1000.0, {"mode": "open_loop"})
    return p


def test_a_link_to_dev_zero_is_refused_at_once(tmp_path):
    link = tmp_path / "zero.csv"
    link.symlink_to("/dev/zero")
    (tmp_path / "zero.yaml").write_text(SIDECAR)
    with pytest.raises(RecordingError, match="is a device: a recording must be a regular file"):
        read_recording(link)
    for cmd in (["identify", str(link)], ["diagnose", str(link)], ["export", str(link), str(tmp_path / "o.h5")]):
        t0 = time.monotonic()
        r = _avis(*cmd)
        assert r.returncode == 2 and "a regular file" in r.stderr and str(link) in r.stderr, (cmd, r.stderr[-500:])
        assert time.monotonic() - t0 < 50


def test_a_fifo_never_blocks_a_reader(tmp_path):
    fifo = tmp_path / "f.csv"
    os.mkfifo(fifo)
    (tmp_path / "f.yaml").write_text(SIDECAR)
    t0 = time.monotonic()
    with pytest.raises(RecordingError, match="is a FIFO"):
        read_header(fifo)
    assert time.monotonic() - t0 < 1.0
    r = _avis("identify", str(fifo), timeout_s=50)
    assert r.returncode == 2 and "is a FIFO" in r.stderr
    r = _avis("import", str(fifo), "--out", str(tmp_path / "o.csv"), "--map", "a=u1", "--rate", "1000", timeout_s=50)
    assert r.returncode == 2 and "is a FIFO" in r.stderr, r.stderr


def test_a_million_columns_and_an_endless_line_are_refused_fast(tmp_path):
    wide = tmp_path / "wide.csv"
    wide.write_text("t," + ",".join(f"c{i}" for i in range(10 ** 6)) + "\n0," + ",".join(["0"] * 10 ** 6) + "\n")
    (tmp_path / "wide.yaml").write_text(SIDECAR)
    t0 = time.monotonic()
    with pytest.raises(RecordingError, match=f"longer than {MAX_LINE_CHARS} characters|at most {MAX_COLUMNS}"):
        read_recording(wide)
    many = tmp_path / "many.csv"
    many.write_text("t," + ",".join(f"c{i}" for i in range(MAX_COLUMNS + 1)) + "\n")
    (tmp_path / "many.yaml").write_text(SIDECAR)
    with pytest.raises(RecordingError, match=f"at most {MAX_COLUMNS}"):
        read_header(many)
    endless = _rec(tmp_path, "endless")
    with open(endless, "a") as fh:
        fh.write("0.2," + "1" * (MAX_LINE_CHARS + 10) + "\n")
    with pytest.raises(RecordingError, match="endless.csv:202: is longer than"):
        read_recording(endless)
    assert time.monotonic() - t0 < 20


def test_a_sidecar_nested_deep_or_huge_is_refused(tmp_path):
    p = _rec(tmp_path)
    p.with_suffix(".yaml").write_text(SIDECAR + "x: " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(RecordingError, match="nests too deep"):
        read_meta(p)
    p.with_suffix(".yaml").write_text(SIDECAR + "#" * (2 << 20) + "\n")
    with pytest.raises(RecordingError, match="larger than"):
        read_meta(p)


def test_archive_links_to_elsewhere_and_a_truncated_archive_are_refused(tmp_path):
    h5py = pytest.importorskip("h5py")
    from avis.archive import ArchiveError

    src = _rec(tmp_path)
    arch = tmp_path / "a.h5"
    assert _avis("export", str(src), str(arch)).returncode == 0
    read_recording(arch)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["y1"] = np.zeros(200)
    soft, ext = tmp_path / "soft.h5", tmp_path / "ext.h5"
    for path, link in ((soft, h5py.SoftLink("/signals/u1")), (ext, h5py.ExternalLink(str(other), "/y1"))):
        path.write_bytes(arch.read_bytes())
        with h5py.File(path, "a") as f:
            del f["signals"]["y1"]
            f["signals"]["y1"] = link
        with pytest.raises(ArchiveError, match="not a dataset of this file"):
            read_recording(path)
    cut = tmp_path / "cut.h5"
    cut.write_bytes(arch.read_bytes()[: arch.stat().st_size // 2])
    with pytest.raises(ArchiveError):
        read_recording(cut)
    r = _avis("identify", str(cut))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "cut.h5" in r.stderr, r.stderr[-800:]


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=400))
def test_any_bytes_as_a_recording_give_a_recording_error_property(tmp_path_factory, raw):
    d = tmp_path_factory.mktemp("fuzz")
    p = d / "x.csv"
    p.write_bytes(raw)
    (d / "x.yaml").write_text(SIDECAR)
    try:
        read_recording(p)
    except RecordingError:
        pass  # a clear, located refusal; anything else escaping is a bug


@settings(max_examples=100, deadline=None)
@given(st.text(max_size=300))
def test_any_sidecar_text_gives_a_recording_error_property(tmp_path_factory, text):
    d = tmp_path_factory.mktemp("side")
    p = _rec(d)
    p.with_suffix(".yaml").write_text(text)
    try:
        read_meta(p)
    except RecordingError:
        pass


def test_a_last_line_cut_by_a_full_disk_loses_only_that_row(tmp_path):
    p = _rec(tmp_path, "cut")
    text = p.read_text()
    p.write_text(text + "0.2,0.19866")  # a row cut mid-line, no newline
    with pytest.warns(UserWarning, match="cut.csv:202: the last line is cut"):
        rec = read_recording(p)
    assert rec.n_samples == 200
    p.write_text(text.rstrip("\n"))  # a whole last row without its newline is a row
    assert read_recording(p).n_samples == 200
    p.write_text(text + "0.2,x,1\n0.201,1,1\n")  # inside the file a bad row is still refused
    with pytest.raises(RecordingError, match="cut.csv:202"):
        read_recording(p)


def test_a_sample_too_large_to_square_is_refused_by_identify_and_diagnose(tmp_path):
    rec = tmp_path / "rec.csv"
    assert _avis("simulate", "--out", str(rec), "--duration", "20").returncode == 0
    lines = rec.read_text().splitlines()
    cells = lines[100].split(",")
    cells[5] = "1e308"  # finite, so the format allows it; its square is not
    lines[100] = ",".join(cells)
    rec.write_text("\n".join(lines) + "\n")
    for cmd in ("identify", "diagnose"):
        r = _avis(cmd, str(rec), timeout_s=300)
        assert r.returncode == 2 and "too large to square" in r.stderr and "Traceback" not in r.stderr, r.stderr[-600:]


def test_a_million_columns_are_refused_by_the_command_line(tmp_path):
    wide = tmp_path / "wide.csv"
    wide.write_text("t," + ",".join(f"c{i}" for i in range(10 ** 6)) + "\n0," + ",".join(["0"] * 10 ** 6) + "\n")
    (tmp_path / "wide.yaml").write_text(SIDECAR)
    t0 = time.monotonic()
    r = _avis("identify", str(wide))
    assert r.returncode == 2 and "wide.csv:1" in r.stderr and "Traceback" not in r.stderr, r.stderr[-600:]
    assert time.monotonic() - t0 < 50
