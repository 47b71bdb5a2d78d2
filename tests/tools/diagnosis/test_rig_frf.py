"""FRF-based rig diagnosis (tools/diagnosis/rig_frf.py): the actuator rig's coil pole, eq. (31)."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from avis.config import parse_rig
from avis.recording import write_recording
from avis.tools.diagnosis.diagnose import diagnose_rig
from avis.tools.identification import excitation as ex

FS = 5000.0
COIL = """format: avis-rig/1
rig: coil
kind: actuator
actuator:
  moving_mass_kg: 0.34275
  stiffness_N_per_m: 9000
  damping_Ns_per_m: 25
  force_constant_N_per_A: 12
  resistance_ohm: 6.34
"""
TRUE = {"m": 0.34275, "k": 10200.0, "d": 20.7, "C2": 14.7, "R": 6.34}


def _actuator_recording(tmp, L: float, excitation: str):
    m, k, d, C2, R = TRUE["m"], TRUE["k"], TRUE["d"], TRUE["C2"], TRUE["R"]
    den = [m * L, R * m + d * L, d * R + k * L, k * R] if L else [R * m, d * R, k * R]  # eq. (31)
    if excitation == "multisine":
        u = ex.multisine(5000, 6, FS, (5, 1500), seed=3).signal
    else:
        u = ex.band_limited_noise(20, FS, (5, 1500), seed=1).signal
    up = scipy.signal.resample_poly(u, 8, 1)
    _, y, _ = scipy.signal.lsim(([-m * C2, 0, 0], den), up, np.arange(up.size) / (FS * 8))
    y = y[::8] + 0.01 * np.std(y) * np.random.default_rng(2).standard_normal(u.size)
    return write_recording(tmp / f"coil_{excitation}_{L}.csv", ["t", "u1", "y1"],
                           np.column_stack([np.arange(u.size) / FS, u, y]), FS, {"units": {"u1": "V", "y1": "N"}})


@pytest.mark.parametrize("excitation", ["noise", "multisine"])
def test_coil_inductance_is_found_as_actuator_lag(tmp_path, excitation):
    rig = parse_rig(COIL, str(tmp_path / "coil.yaml"))
    doc = diagnose_rig(_actuator_recording(tmp_path, 2e-3, excitation), rig).json
    assert [f["effect"] for f in doc["findings"]] == ["actuator_lag"]
    corner = doc["findings"][0]["parameters"]["corner_hz"]["value"]
    assert corner == pytest.approx(TRUE["R"] / (2 * np.pi * 2e-3), rel=0.01)
    assert doc["residual"]["final"] < 3 * doc["residual"]["noise_floor"] and doc["unexplained"] == []
    assert doc["excitation"]["method"] == ("bla" if excitation == "multisine" else "h1_welch")


def test_actuator_without_inductance_is_clean_and_updated(tmp_path):
    rig = parse_rig(COIL, str(tmp_path / "coil.yaml"))
    doc = diagnose_rig(_actuator_recording(tmp_path, 0.0, "noise"), rig).json
    assert doc["findings"] == [] and doc["unexplained"] == []
    p = doc["parameters"]
    assert p["stiffness_N_per_m"]["updated"] == pytest.approx(TRUE["k"], rel=0.01)
    assert p["force_constant_N_per_A"]["updated"] == pytest.approx(TRUE["C2"], rel=0.01)
    assert doc["residual"]["nominal"] > 10 * doc["residual"]["parameters_updated"]
