"""The real Silverbox recording end to end (slow; the recording is in tests/data/silverbox)."""
from __future__ import annotations

from pathlib import Path

import pytest

from avis.config import load_rig
from avis.importer import ImportSpec, import_csv
from avis.tools.diagnosis.diagnose import diagnose_rig

ROOT = Path(__file__).resolve().parents[3]
SOURCE = ROOT / "tests" / "data" / "silverbox" / "Schroeder80mV.csv"


@pytest.mark.slow
@pytest.mark.skipif(not SOURCE.exists(), reason="the Silverbox recording is not on this machine")
def test_silverbox_cubic_spring_from_the_data(tmp_path):
    spec = ImportSpec(mapping={"V1": "u1", "V2": "x1"}, sample_rate_hz=1e7 / 2**14, units={"u1": "V", "x1": "V"})
    rec = import_csv(SOURCE, tmp_path / "silverbox.csv", spec)
    doc = diagnose_rig(rec, load_rig(ROOT / "config" / "rigs" / "silverbox.yaml")).json
    assert doc["excitation"]["bla"]["nonlinear"]
    assert doc["findings"][0]["effect"] == "cubic_stiffness"
    assert doc["findings"][0]["parameters"]["k3_N_per_m3"]["value"] > 0  # hardening
    td = doc["time_domain"]
    assert td["final"]["nrmse"] < 0.1 * td["updated_linear"]["nrmse"]
    assert doc["residual"]["final"] < 3 * doc["residual"]["noise_floor"]
