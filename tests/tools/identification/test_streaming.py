"""FRFs and transmissibility streamed from disk equal the in-memory estimates, and the column
statistics of one pass equal numpy's over the whole recording."""
from __future__ import annotations

import numpy as np
import pytest

from avis.plant import TableParameters
from avis.recording import read_recording
from avis.tools.identification.frf import frf_from_recording
from avis.tools.identification.transmissibility import estimate_transmissibility
from avis.tools.identification.streaming import column_stats, frf_from_csv, transmissibility_from_csv
from tests.identify_data import simulate_table, write_sim_recording


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    sim = simulate_table(TableParameters(), duration_s=24.0, fs=1000.0, seed=5, floor_rms_m_per_s2=0.05)
    return write_sim_recording(tmp_path_factory.mktemp("st") / "r.csv", sim)


def test_column_stats_match_numpy(recording):
    rec = read_recording(recording)
    st = column_stats(recording, chunk_rows=1001)
    assert st.n_samples == rec.n_samples and st.columns == rec.columns
    np.testing.assert_allclose(st.mean, rec.data.mean(axis=0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(st.std, rec.data.std(axis=0), rtol=1e-9)


def test_streamed_frf_and_transmissibility_equal_in_memory(recording):
    rec = read_recording(recording)
    mem = frf_from_recording(rec, nperseg=2048)
    disk = frf_from_csv(recording, nperseg=2048, chunk_rows=3000)
    np.testing.assert_allclose(disk.H, mem.H, rtol=1e-9)
    np.testing.assert_allclose(disk.H_std, mem.H_std, rtol=1e-7)
    Tm = estimate_transmissibility(rec.signals("b"), rec.signals("y"), rec.sample_rate_hz, forces=rec.signals("u"),
                                   nperseg=2048)
    Td = transmissibility_from_csv(recording, nperseg=2048, chunk_rows=3000)
    np.testing.assert_allclose(Td.H, Tm.H, rtol=1e-8)
