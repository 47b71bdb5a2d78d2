"""Tests of avis.recording: the interchange format's reader refuses what the format
document lists, naming file, line and column; the writer's output reads back."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from avis.recording import (
    FORMAT,
    Recording,
    RecordingError,
    RecordingWriter,
    iter_chunks,
    read_recording,
    standard_columns,
    write_recording,
)

RATE = 100.0
COLS = standard_columns(("u", "y"))


def _write(tmp: Path, csv_text: str, meta: dict | str | None = None, name: str = "rec") -> Path:
    path = tmp / f"{name}.csv"
    path.write_text(csv_text, encoding="utf-8")
    if meta is None:
        meta = {"format": FORMAT, "sample_rate_hz": RATE, "mode": "open_loop"}
    text = meta if isinstance(meta, str) else yaml.safe_dump(meta)
    path.with_suffix(".yaml").write_text(text, encoding="utf-8")
    return path


def _good_lines(n: int = 10, ncol: int = 9) -> list[str]:
    rows = [",".join(["t"] + COLS[1:ncol])]
    for i in range(n):
        rows.append(",".join([f"{i / RATE:.10g}"] + [f"{0.1 * (i + j):.6g}" for j in range(1, ncol)]))
    return rows


def _expect(path: Path, line: int | None, column: str | None, match: str) -> RecordingError:
    with pytest.raises(RecordingError, match=match) as info:
        read_recording(path)
    err = info.value
    assert err.line == line and err.column == column
    assert str(path.name) in str(err)
    return err


def test_good_recording_reads(tmp_path):
    rec = read_recording(_write(tmp_path, "\n".join(_good_lines()) + "\n\n"))
    assert isinstance(rec, Recording)
    assert rec.columns == tuple(COLS) and rec.n_samples == 10 and rec.sample_rate_hz == RATE
    assert rec.signals("u").shape == (10, 4) and rec.signals("b") is None
    np.testing.assert_allclose(rec["y1"], 0.1 * (np.arange(10) + 5))
    assert rec.meta["mode"] == "open_loop"


# -- broken time column ----------------------------------------------------------------------

def test_time_going_backwards_is_refused(tmp_path):
    lines = _good_lines()
    cells = lines[6].split(",")
    cells[0] = "0.01"  # sample 6 (line 7) repeats an earlier time
    lines[6] = ",".join(cells)
    _expect(_write(tmp_path, "\n".join(lines)), 7, "t", "not strictly increasing")


def test_non_uniform_time_is_refused(tmp_path):
    lines = _good_lines()
    cells = lines[4].split(",")
    cells[0] = "0.0305"  # a 5 ms jitter at line 5
    lines[4] = ",".join(cells)
    _expect(_write(tmp_path, "\n".join(lines)), 5, "t", "non-uniform time")


def test_time_at_the_wrong_rate_is_refused(tmp_path):
    path = _write(tmp_path, "\n".join(_good_lines()), {"format": FORMAT, "sample_rate_hz": 200.0})
    _expect(path, 3, "t", "differs from 1/sample_rate_hz")


def test_non_numeric_time_is_refused(tmp_path):
    lines = _good_lines()
    lines[3] = "0:02" + lines[3][lines[3].index(","):]
    _expect(_write(tmp_path, "\n".join(lines)), 4, "t", "not a number: '0:02'")


def test_header_without_t_first_is_refused(tmp_path):
    lines = _good_lines()
    lines[0] = lines[0].replace("t,", "time,", 1)
    _expect(_write(tmp_path, "\n".join(lines)), 1, "time", "first column must be 't'")


# -- sidecar ---------------------------------------------------------------------------------

def test_missing_sample_rate_is_refused(tmp_path):
    path = _write(tmp_path, "\n".join(_good_lines()), {"format": FORMAT, "mode": "open_loop"})
    with pytest.raises(RecordingError, match="rec.yaml:1: key 'sample_rate_hz' is missing"):
        read_recording(path)


@pytest.mark.parametrize("rate,line", [("-5", 2), ("fast", 2), (".nan", 2), ("true", 2)])
def test_bad_sample_rate_is_refused_at_its_line(tmp_path, rate, line):
    path = _write(tmp_path, "\n".join(_good_lines()), f"format: {FORMAT}\nsample_rate_hz: {rate}\n")
    with pytest.raises(RecordingError, match="must be a positive number") as info:
        read_recording(path)
    assert info.value.line == line and info.value.file.endswith("rec.yaml")


def test_missing_or_wrong_format_and_missing_sidecar(tmp_path):
    path = _write(tmp_path, "\n".join(_good_lines()), {"sample_rate_hz": RATE})
    with pytest.raises(RecordingError, match="key 'format' is missing"):
        read_recording(path)
    path = _write(tmp_path, "\n".join(_good_lines()), "sample_rate_hz: 100\nformat: avis-recording/2\n")
    with pytest.raises(RecordingError, match="rec.yaml:2: key 'format' must be avis-recording/1"):
        read_recording(path)
    path.with_suffix(".yaml").unlink()
    with pytest.raises(RecordingError, match="rec.yaml: cannot read the recording's sidecar"):
        read_recording(path)
    path.with_suffix(".yaml").write_text("format: [unclosed\n")
    with pytest.raises(RecordingError, match="is not valid YAML"):
        read_recording(path)
    path.with_suffix(".yaml").write_bytes(b"format: \xff\xfe\n")
    with pytest.raises(RecordingError, match="not UTF-8"):
        read_recording(path)


# -- cells and lines -------------------------------------------------------------------------

@pytest.mark.parametrize("token", ["nan", "NaN", "inf", "-inf"])
def test_nan_cells_are_refused(tmp_path, token):
    lines = _good_lines()
    cells = lines[8].split(",")
    cells[5] = token
    lines[8] = ",".join(cells)
    _expect(_write(tmp_path, "\n".join(lines)), 9, "y1", "non-finite value")


@pytest.mark.parametrize("token", ["", "abc", "1.2.3", "1,5e", "1_000", '"0.5"'])
def test_non_numeric_cells_are_refused(tmp_path, token):
    lines = _good_lines()
    cells = lines[2].split(",")
    cells[3] = token
    lines[2] = ",".join(cells)
    path = _write(tmp_path, "\n".join(lines))
    with pytest.raises(RecordingError) as info:
        read_recording(path)
    # A token with a comma makes the line ragged instead; both name line 3.
    assert info.value.line == 3
    if "," not in token:
        assert info.value.column == "u3" and "not a number" in str(info.value)


def test_ragged_lines_are_refused(tmp_path):
    lines = _good_lines()
    lines[5] += ",0.0"
    _expect(_write(tmp_path, "\n".join(lines)), 6, None, "has 10 cells, the header has 9 \\(ragged line\\)")
    lines = _good_lines()
    lines[7] = lines[7].rsplit(",", 1)[0]
    _expect(_write(tmp_path, "\n".join(lines)), 8, None, "has 8 cells")
    lines = _good_lines()
    lines.insert(4, "")  # an empty line inside the samples
    _expect(_write(tmp_path, "\n".join(lines)), 5, None, "ragged")


def test_header_problems(tmp_path):
    lines = _good_lines()
    lines[0] = "t,u1,u1,u3,u4,y1,y2,y3,y4"
    _expect(_write(tmp_path, "\n".join(lines)), 1, "u1", "appears twice")
    lines[0] = "t,u1,,u3,u4,y1,y2,y3,y4"
    _expect(_write(tmp_path, "\n".join(lines)), 1, None, "column 3 has an empty name")
    _expect(_write(tmp_path, ""), 1, None, "no header")
    _expect(_write(tmp_path, lines[0].replace(",,", ",u2,") + "\n"), 2, None, "no samples")


def test_byte_order_mark_and_crlf_are_accepted(tmp_path):
    text = "\ufeff" + "\r\n".join(_good_lines()) + "\r\n"
    rec = read_recording(_write(tmp_path, text))
    assert rec.columns[0] == "t" and rec.n_samples == 10


def test_extra_columns_and_unknown_keys_are_kept(tmp_path):
    lines = _good_lines()
    lines = [ln + (",temp_C" if i == 0 else f",{20 + i}") for i, ln in enumerate(lines)]
    path = _write(tmp_path, "\n".join(lines), {"format": FORMAT, "sample_rate_hz": RATE, "operator": "ana"})
    rec = read_recording(path)
    assert rec.has("temp_C") and rec.meta["operator"] == "ana"
    with pytest.raises(KeyError, match="no column 'x1'"):
        rec.column("x1")


def test_writer_streams_blocks_and_sidecar_first(tmp_path):
    path = tmp_path / "stream.csv"
    with RecordingWriter(path, COLS, 2000.0, {"mode": "closed_loop", "controller": "loop_shaping"}) as w:
        assert yaml.safe_load(path.with_suffix(".yaml").read_text())["format"] == FORMAT
        for k in range(3):
            t = (np.arange(100) + 100 * k) / 2000.0
            w.write_rows(np.column_stack([t] + [np.sin(t * (j + 1)) for j in range(8)]))
        w.flush()
    rec = read_recording(path)
    assert rec.n_samples == 300 and rec.meta["controller"] == "loop_shaping"
    with pytest.raises(ValueError, match="first column must be 't'"):
        RecordingWriter(tmp_path / "x.csv", ["u1", "t"], 100.0)


# -- properties ------------------------------------------------------------------------------

_settings = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@_settings
@given(n=st.integers(1, 60), ncol=st.integers(1, 8), rate=st.sampled_from([100.0, 1000.0, 2000.0, 4096.0]),
       data=st.data())
def test_round_trip_property(tmp_path_factory, n, ncol, rate, data):
    values = data.draw(st.lists(st.floats(-1e6, 1e6, allow_nan=False, allow_subnormal=False), min_size=n * ncol,
                                max_size=n * ncol))
    arr = np.array(values).reshape(n, ncol)
    cols = ["t"] + [f"c{j}" for j in range(ncol)]
    t0 = data.draw(st.integers(0, 10**6)) / rate
    full = np.column_stack([t0 + np.arange(n) / rate, arr])
    path = write_recording(tmp_path_factory.mktemp("rt") / "r.csv", cols, full, rate)
    rec = read_recording(path)
    assert rec.columns == tuple(cols)
    np.testing.assert_allclose(rec.data[:, 1:], arr, rtol=1e-8, atol=1e-300)
    np.testing.assert_allclose(rec.t, full[:, 0], rtol=1e-9)


@_settings
@given(row=st.integers(0, 9), col=st.integers(0, 8),
       token=st.sampled_from(["", "x", "nan", "inf", "1.2.3", "--1", "1e", "0x1F", "1_0", "+-2"]))
def test_any_bad_cell_is_located_property(tmp_path_factory, row, col, token):
    lines = _good_lines()
    cells = lines[row + 1].split(",")
    cells[col] = token
    lines[row + 1] = ",".join(cells)
    path = _write(tmp_path_factory.mktemp("bad"), "\n".join(lines))
    with pytest.raises(RecordingError) as info:
        read_recording(path)
    assert info.value.line == row + 2
    assert info.value.column == COLS[col]


@_settings
@given(row=st.integers(0, 9), delta=st.sampled_from([-2, -1, 1, 3]))
def test_any_ragged_line_is_located_property(tmp_path_factory, row, delta):
    lines = _good_lines()
    cells = lines[row + 1].split(",")
    cells = cells[:delta] if delta < 0 else cells + ["0"] * delta
    lines[row + 1] = ",".join(cells)
    path = _write(tmp_path_factory.mktemp("rag"), "\n".join(lines))
    if row == 9 and delta < 0:  # the last line, short and without its newline: a cut row (issue 26)
        with pytest.warns(UserWarning, match="the last line is cut"):
            assert read_recording(path).n_samples == 9
        return
    with pytest.raises(RecordingError, match="ragged") as info:
        read_recording(path)
    assert info.value.line == row + 2


@_settings
@given(text=st.text(alphabet=st.sampled_from(list("t,0123456789.-e\n naNiIf_")), max_size=200))
def test_arbitrary_text_gives_a_recording_or_a_recording_error(tmp_path_factory, text):
    """Fuzz: the reader never fails with anything but RecordingError, and what it accepts is
    finite and uniformly timed."""
    path = _write(tmp_path_factory.mktemp("fz"), text)
    try:
        rec = read_recording(path)
    except RecordingError as exc:
        assert exc.file.endswith("rec.csv")
        return
    assert np.isfinite(rec.data).all() and rec.columns[0] == "t"
    if rec.n_samples > 1:
        assert np.allclose(np.diff(rec.t), 1 / RATE, rtol=2e-3)


# -- block-by-block reading ------------------------------------------------------------------


def test_a_missing_recording_is_named_not_its_sidecar(tmp_path):
    with pytest.raises(RecordingError, match=r"nosuch\.csv: cannot read") as info:
        read_recording(tmp_path / "nosuch.csv")
    assert info.value.file.endswith("nosuch.csv")


@_settings
@given(n=st.integers(1, 40), chunk=st.integers(2, 9))
def test_blocks_join_to_the_whole_recording_property(tmp_path_factory, n, chunk):
    path = _write(tmp_path_factory.mktemp("ch"), "\n".join(_good_lines(n)) + "\n\n")
    whole = read_recording(path).data
    starts, blocks = zip(*iter_chunks(path, chunk_rows=chunk))
    assert list(starts) == list(range(0, n, chunk))
    np.testing.assert_array_equal(np.concatenate(blocks), whole)


@_settings
@given(row=st.integers(0, 19), chunk=st.integers(2, 7), kind=st.sampled_from(["cell", "time", "blank", "ragged"]))
def test_problems_are_located_the_same_at_any_block_size_property(tmp_path_factory, row, chunk, kind):
    """A block boundary never hides a problem nor moves the line it is reported at."""
    lines = _good_lines(20)
    if kind == "cell":
        cells = lines[row + 1].split(",")
        cells[3] = "x"
        lines[row + 1] = ",".join(cells)
    elif kind == "time":
        assume(row > 0)
        cells = lines[row + 1].split(",")
        cells[0] = lines[row].split(",")[0]  # the same time twice
        lines[row + 1] = ",".join(cells)
    elif kind == "blank":
        assume(row < 19)
        lines[row + 1] = ""
    else:
        lines[row + 1] += ",0"
    path = _write(tmp_path_factory.mktemp("loc"), "\n".join(lines))
    with pytest.raises(RecordingError) as whole:
        read_recording(path)
    with pytest.raises(RecordingError) as blocks:
        for _ in iter_chunks(path, chunk_rows=chunk):
            pass
    assert blocks.value.line == whole.value.line == row + 2
    assert str(blocks.value) == str(whole.value)
