"""Sidecar units and calibration to SI factors (avis.units)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from avis.errors import InputError
from avis.units import UnitsError, factor_row, si_factors

COLS = ["t", "u1", "u2", "y1", "y2", "b1", "x1", "temp"]


def test_nothing_stated_means_si():
    assert si_factors({}, COLS, "r.yaml") == {c: 1.0 for c in COLS if c not in ("t", "temp")}
    assert factor_row({}, COLS, "r.yaml") is None


def test_convertible_units_need_no_calibration():
    f = si_factors({"units": {"y1": "g", "u1": "mN", "x1": "um", "b1": "mm/s^2"}}, COLS, "r.yaml")
    assert f["y1"] == pytest.approx(9.80665)
    assert f["u1"] == pytest.approx(1e-3)
    assert f["x1"] == pytest.approx(1e-6)
    assert f["b1"] == pytest.approx(1e-3)
    assert f["y2"] == 1.0


def test_calibration_factor_converts_volts():
    meta = {"units": {"u1": "V", "y1": "V"}, "calibration": {"u1": 12.5, "y1": 0.98}}
    row = factor_row(meta, COLS, "r.yaml")
    assert row is not None
    assert row[COLS.index("u1")] == 12.5 and row[COLS.index("y1")] == 0.98
    assert row[0] == 1.0 and row[COLS.index("temp")] == 1.0


def test_volts_without_calibration_is_refused_with_the_fix():
    with pytest.raises(UnitsError) as e:
        si_factors({"units": {"y1": "V"}}, COLS, "rec.yaml")
    msg = str(e.value)
    assert msg.startswith("rec.yaml:") and "'y1'" in msg and "calibration: {y1: FACTOR}" in msg
    assert isinstance(e.value, InputError)


@pytest.mark.parametrize("meta,needle", [
    ({"units": {"y1": "N"}}, "not a unit of this column's quantity"),
    ({"units": {"u1": "g"}}, "not a unit of this column's quantity"),
    ({"units": {"y9": "g"}}, "does not have"),
    ({"calibration": {"y1": 0}}, "finite non-zero"),
    ({"calibration": {"y1": float("nan")}}, "finite non-zero"),
    ({"calibration": {"y1": True}}, "finite non-zero"),
    ({"calibration": {"y1": "2"}}, "finite non-zero"),
    ({"calibration": [1, 2]}, "must map columns"),
    ({"units": {"y1": 3}}, "must be text"),
    ({"calibration": {"u1": 2.0}, "calibration_applied": {"u1": 2.0}}, "already"),
])
def test_bad_statements_name_the_column(meta, needle):
    with pytest.raises(UnitsError, match=needle):
        si_factors(meta, COLS, "rec.yaml")


def test_applied_calibration_is_not_applied_again():
    assert si_factors({"calibration_applied": {"u1": 3.0}}, COLS, "r.yaml")["u1"] == 1.0


_values = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True), st.text(max_size=6),
                    st.lists(st.integers(), max_size=2))


@settings(max_examples=300, deadline=None)
@given(units=st.dictionaries(st.sampled_from(COLS + ["zz"]), _values, max_size=4),
       cal=st.dictionaries(st.sampled_from(COLS + ["zz"]), _values, max_size=4))
def test_any_sidecar_gives_finite_factors_or_a_located_error(units, cal):
    try:
        f = si_factors({"units": units, "calibration": cal}, COLS, "rec.yaml")
    except UnitsError as e:
        assert str(e).startswith("rec.yaml:")
        return
    assert set(f) <= set(COLS)
    assert all(math.isfinite(v) and v != 0 for v in f.values())
    row = factor_row({"units": units, "calibration": cal}, COLS, "rec.yaml")
    assert row is None or np.all(np.isfinite(row))


def test_to_si_scales_the_columns_and_says_so(tmp_path):
    from avis.recording import read_recording, write_recording
    from avis.units import to_si

    data = np.column_stack([np.arange(5) / 100.0, np.ones(5), 2 * np.ones(5)])
    p = write_recording(tmp_path / "r.csv", ["t", "u1", "y1"], data, 100.0,
                        {"units": {"u1": "V", "y1": "g"}, "calibration": {"u1": 10.0}})
    rec = to_si(read_recording(p))
    assert np.allclose(rec["u1"], 10.0) and np.allclose(rec["y1"], 2 * 9.80665)
    assert np.allclose(rec.t, data[:, 0])
    assert rec.meta["si_conversion"] == {"u1": 10.0, "y1": pytest.approx(9.80665)}
    plain = read_recording(write_recording(tmp_path / "s.csv", ["t", "u1"], data[:, :2], 100.0, {}))
    assert to_si(plain) is plain


def test_streamed_and_whole_reads_convert_alike(tmp_path):
    from avis.recording import iter_chunks, read_recording, write_recording
    from avis.units import UnitsError

    rng = np.random.default_rng(0)
    data = np.column_stack([np.arange(50) / 100.0, rng.standard_normal((50, 2))])
    p = write_recording(tmp_path / "r.csv", ["t", "u1", "y1"], data, 100.0,
                        {"units": {"u1": "V", "y1": "mg"}, "calibration": {"u1": 12.5}})
    whole = read_recording(p, si=True)
    streamed = np.concatenate([b for _, b in iter_chunks(p, 7, si=True)])
    assert np.array_equal(whole.data, streamed)
    assert np.allclose(streamed[:, 1], 12.5 * data[:, 1]) and np.allclose(streamed[:, 2], 9.80665e-3 * data[:, 2])
    assert np.allclose(read_recording(p).data, data, rtol=1e-6, atol=1e-12)  # without si: the file's own values
    raw = write_recording(tmp_path / "v.csv", ["t", "y1"], data[:, :2], 100.0, {"units": {"y1": "V"}})
    with pytest.raises(UnitsError, match=r"v\.yaml: column 'y1'"):
        next(iter_chunks(raw, si=True))
