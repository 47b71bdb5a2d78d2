"""``avis import``, and ``avis identify`` / ``avis diagnose`` with a rig file: end to end on a messy CSV."""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from avis.cli.main import main
from avis.config import load_rig
from avis.tools.identification import excitation as ex
from avis.tools.identification.rigs import rig_from_config
from tests.tools.rig_data import FS, GAIN, K, simulate_rig, write_rig_file

CONTRACT_KEYS = {"format", "recording", "residual", "parameters", "mismatch", "findings", "unexplained"}


@pytest.fixture(scope="module")
def messy_csv(tmp_path_factory):
    """A cubic rig driven by an odd multisine, written the way the Silverbox file is: quoted header,
    trailing commas, an overload column holding one value, volts, no time column."""
    tmp = tmp_path_factory.mktemp("rigcli")
    u = 0.01 * ex.multisine(1000, 8, FS, (0.5, 60), odd=True, skip_fraction=1 / 3, seed=2).signal
    x = simulate_rig(u, k3=3e5)
    x = x + 0.01 * np.std(x) * np.random.default_rng(0).standard_normal(x.size)
    lines = ['"Ovld","Vin","Vout",'] + [f"{'0' if i == 0 else ''},{a:.8g},{b:.8g}," for i, (a, b) in enumerate(zip(u, x))]
    src = tmp / "daq.csv"
    src.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return tmp, src


def test_import_identify_diagnose_end_to_end(messy_csv, capsys):
    tmp, src = messy_csv
    rec = tmp / "rec.csv"
    assert main(["import", str(src), "--out", str(rec), "--map", "Vin=u1,Vout=x1", "--rate", "250",
                 "--units", "u1=V,x1=V"]) == 0
    assert yaml.safe_load(rec.with_suffix(".yaml").read_text())["units"] == {"u1": "V", "x1": "V"}
    rig = write_rig_file(tmp / "rig.yaml")
    out = tmp / "id.json"
    new = tmp / "updated.yaml"
    assert main(["identify", str(rec), "--config", str(rig), "--json", str(out), "--write-config", str(new)]) == 0
    doc = json.loads(out.read_text())
    assert doc["kind"] == "rig" and doc["frf"]["method"] == "bla" and doc["frf"]["nonlinear"] is True
    assert doc["parameters"]["input_gain_N_per_unit"]["updated"] == pytest.approx(GAIN, rel=0.05)
    assert doc["misfit"]["after"] < doc["misfit"]["before"]
    updated = load_rig(new)  # the written file loads and carries the fitted values
    assert rig_from_config(updated).spring_stiffness_N_per_m == pytest.approx(doc["parameters"]["spring_stiffness_N_per_m"]
                                                                    ["updated"], rel=1e-5)
    dj, rep = tmp / "diag.json", tmp / "report"
    assert main(["diagnose", str(rec), "--config", str(rig), "--json", str(dj), "--report", str(rep)]) == 0
    diag = json.loads(dj.read_text())
    assert CONTRACT_KEYS <= set(diag) and diag["format"] == "avis-diagnosis/1"
    assert diag["findings"][0]["effect"] == "cubic_stiffness"
    assert {m["where"] for m in diag["mismatch"]} == {"x1"}
    assert (rep / "index.html").exists() and (rep / "time_domain.png").exists() and (rep / "bla.png").exists()
    assert "cubic_stiffness" in capsys.readouterr().out
    assert diag["parameters"]["spring_stiffness_N_per_m"]["final"] == pytest.approx(K, rel=0.02)


def test_import_error_exits_2_naming_line_and_column(messy_csv, capsys):
    tmp, src = messy_csv
    rc = main(["import", str(src), "--out", str(tmp / "bad.csv"), "--map", "Ovld=u1,Vout=x1", "--rate", "250"])
    assert rc == 2
    assert f"{src}:3: column 'Ovld': is empty" in capsys.readouterr().err
    assert not (tmp / "bad.csv").exists()


def test_rig_diagnose_refuses_bad_input_and_writes_nothing(messy_csv, tmp_path, capsys):
    tmp, _ = messy_csv
    rig = tmp_path / "rig.yaml"
    rig.write_text("format: avis-rig/1\nrig: x\nkind: single_mount\nsingle_mount:\n  mass_kg: 0\n", encoding="utf-8")
    out = tmp_path / "d.json"
    assert main(["diagnose", str(tmp / "rec.csv"), "--config", str(rig), "--json", str(out)]) == 2
    assert f"{rig}:5: key 'single_mount.mass_kg'" in capsys.readouterr().err
    assert not out.exists()
