"""Level segmentation, the sidecar's level key, the leakage kernel, and bad recordings."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.tools.diagnosis.data import DiagnosisInputError, find_levels, segments_from_meta
from avis.tools.identification.frf import leakage_kernel


def _steps(levels, seconds, fs=200.0, seed=0):
    rng = np.random.default_rng(seed)
    return np.vstack([lv * rng.standard_normal((int(s * fs), 4)) for lv, s in zip(levels, seconds)])


def test_three_rising_levels_are_found_with_their_rms():
    u = _steps([0.5, 1.0, 2.0], [20, 20, 20])
    segs = find_levels(u, 200.0)
    assert len(segs) == 3
    assert [round(s.force_rms_N, 1) for s in segs] == [0.5, 1.0, 2.0]
    # The transition window is dropped, the rest kept.
    assert segs[0].start == 0 and segs[-1].stop == u.shape[0]
    assert all(s.stop - s.start >= 19 * 200 for s in segs)


def test_constant_level_is_one_segment_and_zero_force_is_an_error():
    assert len(find_levels(_steps([1.0], [30]), 200.0)) == 1
    with pytest.raises(DiagnosisInputError, match="zero"):
        find_levels(np.zeros((4000, 4)), 200.0)
    with pytest.raises(DiagnosisInputError, match="too short"):
        find_levels(np.ones((10, 4)), 200.0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0.05, 20.0), st.integers(0, 30)), min_size=1, max_size=5))
def test_find_levels_never_fails_unexpectedly(parts):
    levels = [lv for lv, _ in parts]
    secs = [s for _, s in parts]
    if sum(secs) == 0:
        secs[0] = 1
    u = _steps(levels, secs, fs=100.0)
    try:
        segs = find_levels(u, 100.0)
    except DiagnosisInputError:
        return
    for s in segs:
        assert 0 <= s.start < s.stop <= u.shape[0] and s.force_rms_N > 0
    assert all(a.stop <= b.start for a, b in zip(segs, segs[1:]))


@settings(max_examples=60, deadline=None)
@given(st.one_of(st.none(), st.integers(), st.text(max_size=5), st.lists(st.one_of(st.lists(st.one_of(st.floats(allow_nan=True), st.text(max_size=3)),
                                                        max_size=3), st.integers(), st.text(max_size=4)), max_size=4)))
def test_levels_key_is_parsed_or_rejected_by_name(spec):
    u = np.ones((1000, 4))
    try:
        segs = segments_from_meta({"levels_s": spec}, 100.0, 1000, u)
    except DiagnosisInputError as exc:
        assert "levels_s" in str(exc)
        return
    assert segs is None or all(0 <= s.start < s.stop <= 1000 for s in segs)


def test_leakage_kernel_is_a_symmetric_normalised_window():
    nu, c = leakage_kernel(2000, 2000.0, "hann", 6, 2.5)
    assert c.sum() == pytest.approx(1.0)
    assert np.allclose(c, c[::-1])
    assert nu[np.argmax(c)] == 0.0
    # Hann: the main lobe (|nu| < 2 bins) carries almost all of it.
    assert c[np.abs(nu) < 2].sum() > 0.999


def test_level_segments_written_by_avis_simulate_are_used():
    u = _steps([1.0, 2.0], [10, 10], fs=100.0)
    meta = {"level_segments": [{"start_s": 0.0, "end_s": 10.0, "level": 1.0}, {"start_s": 10.0, "end_s": 20.0}]}
    segs = segments_from_meta(meta, 100.0, u.shape[0], u)
    assert [(s.start, s.stop) for s in segs] == [(0, 1000), (1000, 2000)]
    with pytest.raises(DiagnosisInputError, match="level_segments"):
        segments_from_meta({"level_segments": [{"start": 0}]}, 100.0, 2000, u)
