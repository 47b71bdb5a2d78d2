"""avis import: messy CSV files from other acquisition systems -> the interchange format (avis/importer.py)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from avis.errors import InputError
from avis.importer import ImportCsvError, ImportSpec, import_csv, parse_pairs, parse_rate
from avis.recording import read_recording

SILVERBOX_LIKE = ('"Ovld2","Ovld1","V1","V2",\n'
                  "0,0,0.005885,0.033315,\n"
                  ",,0.0060811,0.040618,\n"
                  ",,0.0065579,0.028894,\n"
                  ",,0.0063852,0.0050221,\n")
SPEC = ImportSpec(mapping={"V1": "u1", "V2": "x1"}, sample_rate_hz=610.3515625, units={"u1": "V", "x1": "V"})


def _src(tmp: Path, text: str, name: str = "src.csv") -> Path:
    p = tmp / name
    p.write_text(text, encoding="utf-8")
    return p


def test_silverbox_like_file_imports_and_reads_back(tmp_path):
    out = import_csv(_src(tmp_path, SILVERBOX_LIKE), tmp_path / "rec.csv", SPEC)
    rec = read_recording(out)
    assert rec.columns == ("t", "u1", "x1") and rec.sample_rate_hz == 610.3515625
    np.testing.assert_allclose(rec["u1"], [0.005885, 0.0060811, 0.0065579, 0.0063852])
    np.testing.assert_allclose(rec.t, np.arange(4) / 610.3515625, rtol=1e-9)
    assert rec.meta["units"] == {"u1": "V", "x1": "V"} and rec.meta["excitation"] == ["u1"]
    assert rec.meta["imported_from"]["columns"] == {"V1": "u1", "V2": "x1"}


def test_scale_semicolons_bom_comments_and_time_column(tmp_path):
    text = "\ufeff# exported by a DAQ\n\ntime;force [N];disp\n0.000;1.5;2\n0.002;2.5;3\n0.004;3.5;4\n"
    spec = ImportSpec(mapping={"force [N]": "u1", "disp": "x1"}, time_column="time", scale={"x1": 1e-3})
    rec = read_recording(import_csv(_src(tmp_path, text), tmp_path / "r.csv", spec))
    assert rec.sample_rate_hz == pytest.approx(500.0)
    np.testing.assert_allclose(rec["x1"], [2e-3, 3e-3, 4e-3])
    assert rec.meta["calibration_applied"] == {"x1": 1e-3} and "calibration" not in rec.meta


def test_no_header_maps_by_number(tmp_path):
    spec = ImportSpec(mapping={"2": "u1", "3": "y1"}, sample_rate_hz=100, header=False)
    rec = read_recording(import_csv(_src(tmp_path, "9,1,2\n9,3,4\n"), tmp_path / "r.csv", spec))
    np.testing.assert_allclose(rec["y1"], [2, 4])


@pytest.mark.parametrize("text, line, column, match", [
    ('"V1","V2",\n1,2,\n,3,\n', 3, "V1", "is empty"),
    ('"V1","V2",\n1,2,\n1,abc,\n', 3, "V2", "not a number: 'abc'"),
    ('"V1","V2",\n1,2,\n1,nan,\n', 3, "V2", "not a number: 'nan'"),
    ('"V1","V2",\n1,2,\n1\n', 3, "V2", "column 2 is missing"),
    ('"V1","V1",\n1,2,\n', 1, "V1", "appears twice"),
    ('"V1","W2",\n1,2,\n', 1, "V2", "no such column"),
    ('"V1",,"V2"\n1,2,3\n', 1, None, "header cell 2 is empty"),
    ('"V1","V2",\n', 2, None, "no data lines"),
    ("V1 V2\n1 2\n", 1, None, "one column only"),
    ("# only a comment\n", 1, None, "is empty"),
    ('"V1","V2",\n1,1_0,\n', 2, "V2", "not a number"),
])
def test_messy_csv_errors_name_line_and_column(tmp_path, text, line, column, match):
    src = _src(tmp_path, text)
    with pytest.raises(ImportCsvError, match=match) as info:
        import_csv(src, tmp_path / "rec.csv", SPEC)
    err = info.value
    assert (err.line, err.column) == (line, column)
    assert str(err).startswith(str(src))
    assert not (tmp_path / "rec.csv").exists() and not (tmp_path / "rec.yaml").exists()


def test_non_uniform_time_column_is_refused_at_its_line(tmp_path):
    text = "t,u,x\n0,1,1\n0.01,1,1\n0.02,1,1\n0.05,1,1\n"
    spec = ImportSpec(mapping={"u": "u1", "x": "x1"}, time_column="t")
    with pytest.raises(ImportCsvError, match="non-uniform") as info:
        import_csv(_src(tmp_path, text), tmp_path / "r.csv", spec)
    assert (info.value.line, info.value.column) == (5, "t")
    spec_rate = ImportSpec(mapping={"u": "u1", "x": "x1"}, time_column="t", sample_rate_hz=50.0)
    with pytest.raises(ImportCsvError, match="stated sample rate"):
        import_csv(_src(tmp_path, text.rsplit("0.05", 1)[0]), tmp_path / "r.csv", spec_rate)


@pytest.mark.parametrize("kwargs, match", [
    ({"mapping": {}}, "at least one"),
    ({"mapping": {"a": "t"}, "sample_rate_hz": 1.0}, "not a usable"),
    ({"mapping": {"a": "u1", "b": "u1"}, "sample_rate_hz": 1.0}, "mapped twice"),
    ({"mapping": {"a": "u1"}}, "sample rate"),
    ({"mapping": {"a": "u1"}, "sample_rate_hz": -5.0}, "positive"),
    ({"mapping": {"a": "u1"}, "sample_rate_hz": 1.0, "scale": {"x1": 2.0}}, "no source column"),
    ({"mapping": {"a": "u1"}, "sample_rate_hz": 1.0, "scale": {"u1": 0.0}}, "non-zero"),
])
def test_bad_specs_are_refused(kwargs, match):
    with pytest.raises(InputError, match=match):
        ImportSpec(**kwargs)


def test_option_parsers():
    assert parse_pairs("V1=u1, V2=x1", "--map") == {"V1": "u1", "V2": "x1"}
    assert parse_pairs("u1=2.5", "--scale", float) == {"u1": 2.5}
    assert parse_rate("10000000/16384") == pytest.approx(610.3515625)
    for bad in ("x", "1/0", "-3"):
        with pytest.raises(InputError):
            parse_rate(bad)
    with pytest.raises(InputError, match="NAME=VALUE"):
        parse_pairs("V1", "--map")


cell_float = st.floats(-1e6, 1e6, allow_nan=False).map(lambda v: float(f"{v:.6g}"))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=st.lists(st.tuples(cell_float, cell_float), min_size=2, max_size=30),
       delim=st.sampled_from([",", ";", "\t"]), quote=st.booleans(), trailing=st.booleans(),
       pad=st.booleans(), extra_empty=st.booleans())
def test_import_round_trips_any_formatting(tmp_path, rows, delim, quote, trailing, pad, extra_empty):
    q = (lambda s: f'"{s}"') if quote else (lambda s: s)
    sp = " " if pad else ""
    head = [q("flag")] * extra_empty + [q("in"), q("out")]
    lines = [delim.join(head) + (delim if trailing else "")]
    for i, (a, b) in enumerate(rows):
        cells = ([("1" if i == 0 else "")] if extra_empty else []) + [f"{sp}{a!r}{sp}", f"{sp}{b!r}{sp}"]
        lines.append(delim.join(cells) + (delim if trailing else ""))
    src = _src(tmp_path, "\n".join(lines) + "\n", "h.csv")
    spec = ImportSpec(mapping={"in": "u1", "out": "y1"}, sample_rate_hz=1000.0)
    rec = read_recording(import_csv(src, tmp_path / "h_out.csv", spec))
    np.testing.assert_allclose(rec["u1"], [a for a, _ in rows], rtol=1e-8)
    np.testing.assert_allclose(rec["y1"], [b for _, b in rows], rtol=1e-8)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(2, 30), data=st.data(), bad=st.sampled_from(["", "x", "1.2.3", "--1", "inf", "1e", "0x10"]))
def test_a_bad_cell_is_located_exactly(tmp_path, n, data, bad):
    row = data.draw(st.integers(0, n - 1))
    col = data.draw(st.sampled_from(["in", "out"]))
    lines = ['"in","out",']
    for i in range(n):
        cells = ["1.5", "2.5"]
        if i == row:
            cells[0 if col == "in" else 1] = bad
        lines.append(",".join(cells) + ",")
    src = _src(tmp_path, "\n".join(lines) + "\n", "b.csv")
    with pytest.raises(ImportCsvError) as info:
        import_csv(src, tmp_path / "b_out.csv", ImportSpec(mapping={"in": "u1", "out": "y1"}, sample_rate_hz=10.0))
    assert (info.value.line, info.value.column) == (row + 2, col)
