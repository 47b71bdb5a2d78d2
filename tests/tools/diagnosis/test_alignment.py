"""Readings realigned by the chain's whole-sample latency before the FRFs are estimated.

A latency of d samples inside Hann-windowed Welch segments decorrelates forces and readings;
at the table's signal-to-noise ratio that inflates the H1's noise estimate (G_nn) and hides
weak physics. The diagnosis advances the readings by the latency it measures (GCC-PHAT on the
collocated pairs) and multiplies its model by e^{+j w K T}, so offsets stay absolute.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.config import load_payload
from avis.recording import read_recording, write_recording
from avis.tools.diagnosis.concealed import generate
from avis.tools.diagnosis.data import prepare, reading_lag, shifted_rows
from avis.tools.diagnosis.streamed import _realigned, prepare_file


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 60), lag=st.integers(-7, 7), sizes=st.lists(st.integers(1, 13), min_size=1, max_size=12))
def test_streamed_realignment_matches_the_in_memory_shift(n, lag, sizes):
    """Any block sizes: the rows yielded, labelled by the force's row, hold u[n] and y[n + lag]
    exactly as shifted_rows does in memory, and only the rows that have both."""
    rng = np.random.default_rng(n)
    data = rng.standard_normal((n, 5))
    cols = np.array([3, 4])  # the "readings"

    def chunks():
        i, k = 0, 0
        while i < n:
            m = sizes[k % len(sizes)]
            yield i, data[i:i + m]
            i, k = i + m, k + 1

    got = list(_realigned(chunks(), cols, lag))
    want = data.copy()
    want[:, cols] = shifted_rows(data[:, cols], lag)
    lo, hi = max(0, -lag), n - max(0, lag)
    rows = [(j0, b) for j0, b in got]
    if hi <= lo:
        assert sum(b.shape[0] for _, b in rows) == 0
        return
    labels = np.concatenate([np.arange(j0, j0 + b.shape[0]) for j0, b in rows])
    np.testing.assert_array_equal(labels, np.arange(lo, hi))
    np.testing.assert_array_equal(np.concatenate([b for _, b in rows]), want[lo:hi])


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    cfg = load_payload()
    out = {}
    for off in (0.0, 5.0):
        chain = {"timing_offset_samples": off} if off else None
        g = generate("clean", tmp_path_factory.mktemp(f"o{off}"), 4, cfg, chain=chain, state_chain=False)
        out[off] = g.path
    # Readings three rows early (a logger that stamps each reading with a later command's row):
    # the simulator's causal chain cannot make that, a relabelling of its rows can.
    rec = read_recording(out[0.0])
    data = rec.data.copy()
    iy = [rec.columns.index(c) for c in rec.columns if c[0] in "yb"]
    data[:-3, iy] = data[3:, iy]
    meta = {k: v for k, v in rec.meta.items() if k not in ("format", "sample_rate_hz", "columns", "units")}
    out[-3.0] = out[0.0].with_name("early3.csv")
    write_recording(out[-3.0], rec.columns, data[:-3], rec.sample_rate_hz, meta)
    return cfg, out


def test_the_latency_is_measured_in_whole_samples_of_either_sign(pair):
    cfg, paths = pair
    for off, path in paths.items():
        rec = read_recording(path, si=True)
        lag = reading_lag(rec.signals("u"), rec.signals("y"), rec.sample_rate_hz, 2000, (0.9, 800.0))
        assert lag == int(off)


def test_a_latency_does_not_inflate_the_noise_estimate(pair):
    """Same seed, same plant, same noise: the output-noise spectra of the H1 (trace of G_nn per
    line, median ratio over each band) agree within 3 % with and without 5 or -3 samples of
    latency. Without the realignment, 5 samples made them 15 (20-100 Hz) to 35 (above 100 Hz)
    times larger."""
    cfg, paths = pair
    got = {}
    for off, p in paths.items():
        d = prepare_file(p, cfg.table)
        got[off] = (d.freqs_hz, np.real(np.einsum("lhfii->f", d.noise)))
    f0, n0 = got[0.0]
    for off in (5.0, -3.0):
        f, n = got[off]
        common, i0, i1 = np.intersect1d(f0, f, return_indices=True)
        for lo, hi in ((1.0, 20.0), (20.0, 100.0), (100.0, 800.0)):
            m = (common >= lo) & (common < hi)
            assert np.median(n[i1][m] / n0[i0][m]) == pytest.approx(1.0, abs=0.03), (off, lo, hi)


def test_in_memory_and_streamed_paths_realign_alike(pair):
    cfg, paths = pair
    a = prepare(read_recording(paths[5.0], si=True), cfg.table)
    b = prepare_file(paths[5.0], cfg.table, chunk_rows=7777)
    assert a.aligned_samples == b.aligned_samples == 5
    np.testing.assert_allclose(b.H, a.H, rtol=0, atol=1e-12 * np.abs(a.H).max())
    assert [(s.start, s.stop) for s in a.segments] == [(s.start, s.stop) for s in b.segments]
