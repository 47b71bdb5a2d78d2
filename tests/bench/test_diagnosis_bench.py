"""Benchmark: diagnosing a 60 s, 2 kHz recording (target <= 30 s on the 2-core machine).

Run with ``pytest tests/bench/test_diagnosis_bench.py --benchmark-enable``; without it the diagnosis runs
once as a smoke test (pyproject disables benchmarks by default).
"""
from __future__ import annotations

import pytest

from avis.config import load_payload
from avis.tools.diagnosis.concealed import generate
from avis.tools.diagnosis.diagnose import diagnose


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return generate("sensor_gain", tmp_path_factory.mktemp("bench"), seed=4).path


def test_diagnose_60s_recording(benchmark, recording):
    table = load_payload().table
    result = benchmark.pedantic(diagnose, args=(recording, table), rounds=1, iterations=1)
    assert result.json["findings"] and result.json["findings"][0]["effect"] == "sensor_gain"
