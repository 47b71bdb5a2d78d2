"""MATLAB export (avis.matfile, tools/identification/frf_mat, ``avis export ... OUT.mat``): a
recording and a measured FRF read back by scipy.io.loadmat exactly as written, names made valid
for MATLAB without losing the originals, refusals that name the file."""
from __future__ import annotations

import keyword
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.io import loadmat

from avis import matfile
from avis.cli.main import main
from avis.matfile import MatFileError, matlab_names, write_recording_mat
from avis.recording import RecordingWriter, read_recording
from avis.tools.identification.frf import estimate_frf
from avis.tools.identification.frf_mat import write_frf_mat
from avis.tools.identification.uff import write_uff

FS = 2000.0


@pytest.fixture()
def recording(tmp_path):
    rng = np.random.default_rng(7)
    path = tmp_path / "run.csv"
    cols = ["t", "a1", "a2", "u1", "b1", "2nd", "temp C"]
    with RecordingWriter(path, cols, FS, {"mode": "passive", "payload": "default", "excitation": ["u1"],
                                          "units": {"a1": "m/s^2"}, "note": None, "chain": {"latency_samples": 2}}) as w:
        t = np.arange(3000) / FS
        w.write_rows(np.column_stack([t] + [rng.standard_normal(t.size) * 10.0 ** rng.integers(-6, 3)
                                            for _ in cols[1:]]))
    return path


def test_a_recording_reads_back_bit_for_bit_with_its_sidecar(recording, tmp_path):
    out, rows = write_recording_mat(recording, tmp_path / "run.mat")
    m = loadmat(out, squeeze_me=True, simplify_cells=True)
    rec = read_recording(recording)
    assert rows == rec.n_samples == 3000
    assert m["fs"] == FS
    assert list(m["columns"]) == list(rec.columns)
    for name, var in zip(rec.columns, m["varnames"]):
        np.testing.assert_array_equal(m[var], rec.column(name))  # float64, bit for bit
    assert m["varnames"][-2:].tolist() == ["x2nd", "temp_C"]
    assert m["meta"]["payload"] == "default" and m["meta"]["chain"]["latency_samples"] == 2
    assert m["meta"]["units"]["a1"] == "m/s^2"


def test_a_measured_frf_reads_back_with_its_statistics(tmp_path):
    rng = np.random.default_rng(3)
    u = rng.standard_normal((40_000, 2))
    y = np.column_stack([np.convolve(u[:, 0], [0.5, 0.3], "same"), np.convolve(u[:, 1], [1.0, -0.2], "same")])
    y += 1e-3 * rng.standard_normal(y.shape)
    frf = estimate_frf(u, y, FS, band_hz=(1.0, 200.0), input_names=("u1", "u2"), output_names=("y1", "y2"))
    m = loadmat(write_frf_mat(tmp_path / "frf.mat", frf), squeeze_me=True, simplify_cells=True)
    np.testing.assert_array_equal(m["f_hz"], frf.freqs_hz)
    np.testing.assert_array_equal(m["H"], frf.H)
    np.testing.assert_array_equal(m["coherence"], frf.coherence)
    assert list(m["input_names"]) == ["u1", "u2"] and m["fs"] == FS
    # the physics survived: the diagonal's low-frequency gain of the two FIR paths
    assert abs(abs(m["H"][0, 0, 0]) - 0.8) < 0.02 and abs(abs(m["H"][0, 1, 1]) - 0.8) < 0.02


def test_avis_export_writes_mat_from_a_recording_and_from_uff(recording, tmp_path, capsys):
    assert main(["export", str(recording), str(tmp_path / "r.mat")]) == 0
    assert "3000 rows" in capsys.readouterr().out
    assert loadmat(tmp_path / "r.mat")["fs"].item() == FS
    assert main(["export", str(recording), str(tmp_path / "r.mat")]) == 2  # exists: refused, not replaced
    assert "--force" in capsys.readouterr().err
    rng = np.random.default_rng(1)
    u = rng.standard_normal((20_000, 1))
    frf = estimate_frf(u, 2.0 * u + 1e-3 * rng.standard_normal(u.shape), FS, band_hz=(1.0, 100.0),
                       input_names=("u1",), output_names=("y1",))
    uff = write_uff(tmp_path / "f.uff", frf)
    assert main(["export", str(uff), str(tmp_path / "f.mat")]) == 0
    m = loadmat(tmp_path / "f.mat", squeeze_me=True)
    np.testing.assert_allclose(np.abs(m["H"]), 2.0, rtol=1e-3)


def test_a_bad_recording_is_refused_with_its_line_and_no_file_left(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    with RecordingWriter(bad, ["t", "a1"], FS, {"mode": "passive"}) as w:
        w.write_rows(np.column_stack([np.arange(10) / FS, np.zeros(10)]))
    lines = bad.read_text().splitlines(keepends=True)
    lines[5] = lines[5].split(",")[0] + ",zz\n"  # a non-numeric cell on line 6
    bad.write_text("".join(lines))
    assert main(["export", str(bad), str(tmp_path / "bad.mat")]) == 2
    err = capsys.readouterr().err
    assert "bad.csv:6: column 'a1'" in err
    assert not list(tmp_path.glob("*.mat")) and not list(tmp_path.glob(".*partial"))


def test_a_variable_over_mat_v5s_block_is_refused(recording, tmp_path, monkeypatch):
    monkeypatch.setattr(matfile, "MAT_VARIABLE_MAX_BYTES", 1000)
    with pytest.raises(MatFileError, match="2 GiB per variable"):
        write_recording_mat(recording, tmp_path / "big.mat")
    assert not list(tmp_path.glob("*.mat"))


_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,62}$")


@settings(max_examples=200, deadline=None)
@given(st.lists(st.text(min_size=0, max_size=80), min_size=1, max_size=12))
def test_matlab_names_are_valid_and_distinct(names):
    out = matlab_names(names)
    assert len(out) == len(names) and len(set(out)) == len(out)
    assert all(_NAME.match(n) and not keyword.iskeyword(n) for n in out)
    valid = [n for n in names if _NAME.match(n) and not keyword.iskeyword(n)
             and n not in ("end", "function", "global", "persistent")]
    if len(valid) == len(names) and len(set(names)) == len(names):
        assert out == names  # names MATLAB already takes are kept as they are
