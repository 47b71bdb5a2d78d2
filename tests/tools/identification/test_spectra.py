"""The segment-by-segment cross-spectral accumulator gives scipy's Welch numbers, however the
record is cut into blocks, and the FRF estimator built on it is unchanged by streaming."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.tools.identification.frf import estimate_frf, estimate_frf_streaming
from avis.tools.identification.spectra import CrossSpectraAccumulator, cross_spectra


def _scipy_matrix(x, fs, nperseg, noverlap, window, detrend):
    # S[f, a, b] = E[X_a conj(X_b)] = csd(x_b, x_a) in scipy's convention.
    xa = x.T[:, None, :]
    xb = x.T[None, :, :]
    f, G = scipy.signal.csd(xb, xa, fs=fs, nperseg=nperseg, noverlap=noverlap, window=window, detrend=detrend,
                            axis=-1)
    return f, np.moveaxis(G, -1, 0)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(64, 700), nch=st.integers(1, 4), nperseg=st.sampled_from([16, 31, 64]),
       overlap=st.sampled_from([0.0, 0.5, 0.75]), window=st.sampled_from(["hann", "boxcar", "hamming"]),
       detrend=st.sampled_from(["constant", "linear", False]), cuts=st.lists(st.integers(0, 700), max_size=5),
       seed=st.integers(0, 2**16))
def test_blocks_give_scipys_welch_property(n, nch, nperseg, overlap, window, detrend, cuts, seed):
    x = np.random.default_rng(seed).standard_normal((n, nch)) + 0.3
    noverlap = int(round(overlap * nperseg))
    f_ref, S_ref = _scipy_matrix(x, 100.0, nperseg, noverlap, window, detrend)
    edges = [0, *sorted(c for c in cuts if c < n), n]
    acc = CrossSpectraAccumulator(nch, 100.0, nperseg, noverlap, window, detrend)
    for a, b in zip(edges[:-1], edges[1:]):
        acc.add(x[a:b])
    sp = acc.result()
    np.testing.assert_allclose(sp.freqs_hz, f_ref)
    np.testing.assert_allclose(sp.S, S_ref, rtol=1e-10, atol=1e-12 * np.abs(S_ref).max())
    assert sp.n_samples == n


def test_hermitian_and_positive_semidefinite():
    x = np.random.default_rng(1).standard_normal((4096, 3))
    S = cross_spectra([x], 3, 1.0, 256, 128).S
    np.testing.assert_allclose(S, np.conj(np.swapaxes(S, 1, 2)))
    assert np.linalg.eigvalsh(S).min() > -1e-12


def test_too_short_and_bad_shapes_are_refused():
    acc = CrossSpectraAccumulator(2, 1.0, 64, 32)
    acc.add(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="fewer than one segment"):
        acc.result()
    with pytest.raises(ValueError, match="shape"):
        acc.add(np.zeros((10, 3)))
    with pytest.raises(ValueError):
        CrossSpectraAccumulator(2, 1.0, 64, 64)


@pytest.mark.parametrize("refs", [False, True])
def test_streamed_frf_equals_the_in_memory_one(refs):
    rng = np.random.default_rng(3)
    n = 20000
    e = rng.standard_normal((n, 2))
    u = e + 0.1 * rng.standard_normal((n, 2))
    b, a = scipy.signal.butter(2, 0.1)
    y = np.column_stack([scipy.signal.lfilter(b, a, u[:, 0]) + 0.5 * u[:, 1], scipy.signal.lfilter(b, a, u[:, 1])])
    y += 0.01 * rng.standard_normal(y.shape)
    whole = estimate_frf(u, y, 1000.0, nperseg=1024, references=e if refs else None)
    stacked = np.hstack([e, u, y] if refs else [u, y])
    blocks = lambda: (stacked[i:i + 777] for i in range(0, n, 777))  # noqa: E731
    streamed = estimate_frf_streaming(blocks, n, 2, 2, 1000.0, with_references=refs, nperseg=1024)
    np.testing.assert_allclose(streamed.H, whole.H, rtol=1e-9)
    np.testing.assert_allclose(streamed.H_std, whole.H_std, rtol=1e-7)
    np.testing.assert_allclose(streamed.coherence, whole.coherence, atol=1e-9)
