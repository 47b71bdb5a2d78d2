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


@pytest.mark.slow
@pytest.mark.skipif(not SOURCE.exists(), reason="the Silverbox recording is not on this machine")
def test_silverbox_held_out_and_validated_between_its_halves(tmp_path):
    """Fit on one half of the file, score on its own held-out part and on the other half: the error in
    millivolts, the noise floor (from the repeated periods) below the final residual, the same cubic
    spring from either half, and the JSON model simulating to the error it reports."""
    import numpy as np

    from avis.recording import write_recording
    from avis.tools.diagnosis.rig_model import read_model, score_model

    spec = ImportSpec(mapping={"V1": "u1", "V2": "x1"}, sample_rate_hz=1e7 / 2**14, units={"u1": "V", "x1": "V"})
    from avis.recording import read_recording

    rec = read_recording(import_csv(SOURCE, tmp_path / "silverbox.csv", spec))
    half = rec.n_samples // 2
    parts = []
    for name, sl in (("first", slice(0, half)), ("second", slice(half, rec.n_samples))):
        data = np.column_stack([rec.t[sl] - rec.t[sl][0], rec["u1"][sl], rec["x1"][sl]])
        parts.append(write_recording(tmp_path / f"{name}.csv", ["t", "u1", "x1"], data, rec.sample_rate_hz,
                                     {"excitation": ["u1"], "units": {"u1": "V", "x1": "V"}}))
    rig = load_rig(ROOT / "config" / "rigs" / "silverbox.yaml")
    for fit_on, other in (parts, parts[::-1]):
        doc = diagnose_rig(fit_on, rig, validate=other).json
        assert doc["findings"][0]["effect"] == "cubic_stiffness"
        assert doc["findings"][0]["parameters"]["k3_N_per_m3"]["value"] == pytest.approx(7.34e5, rel=0.01)
        td, v, r = doc["time_domain"], doc["validation"], doc["residual"]
        assert td["unit"] == v["unit"] == "V" and " mV" in doc["verdict"]
        assert r["noise_floor"] < r["final"] < 2 * r["noise_floor"]
        assert v["noise_floor"] < v["final"]["nrmse"] < 0.01 and v["final"]["rms"] < 0.5e-3  # volts
        assert abs(v["final"]["mean"]) < 0.05 * v["final"]["rms"]  # the model's offsets carry over
        model, mdoc = read_model(doc)
        h = mdoc["held_out"]
        own = read_recording(fit_on)
        e = score_model(model, mdoc, own["u1"], own["x1"], h["start_sample"], h["stop_sample"], h["warmup_samples"],
                        h["oversample"])
        assert e.rms == pytest.approx(td["final"]["rms"], rel=1e-6)
