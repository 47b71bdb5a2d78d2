"""Benchmark (pytest-benchmark): identify from a 60 s, 2 kHz, 12-column recording.

Issue 6's target is <= 5 s on the project machine (2 shared cores) for reading the recording,
estimating the 16 FRFs and the transmissibility, and updating k, ka, Da. The plots of
``--report`` are not included (they are matplotlib's time, not the identification's).
Run with ``pytest tests/bench/test_identification_bench.py --benchmark-enable``; the default run (benchmarks
disabled in pyproject) executes it once as a test.
"""
from __future__ import annotations

import pytest

from avis.plant import SEED_PRE_UPDATE, SEED_UPDATED
from avis.tools.identification.frf import frf_from_recording
from avis.tools.identification.transmissibility import estimate_transmissibility
from avis.recording import read_recording
from avis.tools.identification.updating import update_parameters

from tests.identify_data import simulate_table, write_sim_recording


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    sim = simulate_table(SEED_PRE_UPDATE, 60.0, 2000.0, seed=41, sensor_noise_rms=1e-3, floor_rms_m_per_s2=0.01)
    path = write_sim_recording(tmp_path_factory.mktemp("bench") / "rec.csv", sim, prefixes=("u", "y", "b"))
    rec = read_recording(path)
    assert rec.data.shape == (120000, 13)  # t + 12 signal columns
    return path


def identify(path):
    rec = read_recording(path)
    frf = frf_from_recording(rec)
    T = estimate_transmissibility(rec.signals("b"), rec.signals("y"), rec.sample_rate_hz, forces=rec.signals("u"))
    return update_parameters(frf, SEED_UPDATED), T


def test_identify_60s_2khz_12_columns(benchmark, recording):
    result, T = benchmark.pedantic(identify, args=(recording,), rounds=3, iterations=1)
    assert result.values["k"] == pytest.approx(7282.0, rel=0.02)
    assert result.values["ka"] == pytest.approx(10200.0, rel=0.02)
    assert result.values["Da"] == pytest.approx(20.7, rel=0.02)
    assert T.H.shape[1:] == (1, 5)
