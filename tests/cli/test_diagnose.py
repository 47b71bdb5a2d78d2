"""``avis diagnose``: the contract's command, JSON keys, exit codes, report; nothing written on failure."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from avis.cli.main import main
from avis.config import default_config_path
from avis.tools.diagnosis.concealed import generate
from avis.recording import standard_columns, write_recording

CONTRACT_RESIDUAL = {"nominal", "parameters_updated", "final", "noise_floor", "metric"}
CONTRACT_PARAMS = {"spring_stiffness_N_per_m", "actuator_stiffness_N_per_m", "actuator_damping_Ns_per_m",
                   "mass_kg", "inertia_xx_kgm2", "inertia_yy_kgm2"}


@pytest.fixture(scope="module")
def flex_recording(tmp_path_factory) -> Path:
    return generate("plate_flex", tmp_path_factory.mktemp("cli"), seed=2).path


def test_diagnose_writes_contract_json_and_report(flex_recording, tmp_path):
    out, rep = tmp_path / "out.json", tmp_path / "report"
    rc = main(["diagnose", str(flex_recording), "--json", str(out), "--report", str(rep), "--quiet"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "avis-diagnosis/1"
    assert doc["recording"] == str(flex_recording)
    assert CONTRACT_RESIDUAL <= set(doc["residual"])
    assert CONTRACT_PARAMS <= set(doc["parameters"])
    for v in doc["parameters"].values():
        assert {"nominal", "updated", "std"} <= set(v)
    for m in doc["mismatch"]:
        assert {"where", "band_hz", "share"} <= set(m)
    top = doc["findings"][0]
    assert {"effect", "channel", "parameters", "residual_before", "residual_after", "evidence",
            "indistinguishable_from"} <= set(top)
    assert top["effect"] == "plate_flex" and top["channel"] is None
    assert {"frequency_hz", "damping_ratio"} <= set(top["parameters"])
    assert all({"value", "std"} <= set(p) for p in top["parameters"].values())
    # The report reads top to bottom: the verdict comes before any plot.
    # One self-contained file: every figure inline (the PNGs also beside it, for slides).
    index = (rep / "index.html").read_text()
    assert index.index('class="verdict"') < index.index("<img")
    pngs = ("frf_fit.png", "residual_bands.png", "residual_combinations.png", "finding_1_plate_flex.png")
    for png in pngs:
        assert (rep / png).stat().st_size > 10_000
    assert index.count('<img src="data:image/png;base64,') == len(pngs) and 'src="finding' not in index


def test_diagnose_report_in_markdown_on_request(flex_recording, tmp_path):
    rep = tmp_path / "report"
    assert main(["diagnose", str(flex_recording), "--report", str(rep), "--report-format", "md", "--quiet"]) == 0
    md = (rep / "index.md").read_text()
    assert not (rep / "index.html").exists()
    assert md.index("**") < md.index("![") and "(finding_1_plate_flex.png)" in md


def _assert_nothing_written(tmp_path: Path, out: Path, rep: Path) -> None:
    assert not out.exists() and not rep.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_unusable_recording_exits_2_and_writes_nothing(tmp_path, capsys):
    out, rep = tmp_path / "out.json", tmp_path / "rep"
    # No actuator forces in it: no columns u1..u4.
    n = 4000
    rec = write_recording(tmp_path / "no_u.csv", standard_columns(("y",)),
                          np.column_stack([np.arange(n) / 2000.0, np.random.default_rng(0).standard_normal((n, 4))]),
                          2000.0)
    # The sidecar names no payload: refused with what to pass ...
    assert main(["diagnose", str(rec), "--json", str(out), "--report", str(rep), "--quiet"]) == 2
    assert "pass --config FILE" in capsys.readouterr().err
    # ... and with one, the data's own problem.
    assert main(["diagnose", str(rec), "--config", str(default_config_path()), "--json", str(out), "--report",
                 str(rep), "--quiet"]) == 2
    assert "u1" in capsys.readouterr().err
    _assert_nothing_written(tmp_path, out, rep)
    # Too short for the FRF segments.
    rng = np.random.default_rng(1)
    short = write_recording(tmp_path / "short.csv", standard_columns(("u", "y")),
                            np.column_stack([np.arange(n) / 2000.0, rng.standard_normal((n, 8))]), 2000.0)
    assert main(["diagnose", str(short), "--config", str(default_config_path()), "--json", str(out), "--quiet"]) == 2
    assert "too short" in capsys.readouterr().err
    # Missing sidecar, and a broken CSV: the reader's message names file and line.
    (tmp_path / "nosidecar.csv").write_text("t,u1\n0,1\n")
    assert main(["diagnose", str(tmp_path / "nosidecar.csv"), "--json", str(out), "--quiet"]) == 2
    assert "nosidecar.yaml" in capsys.readouterr().err
    bad = tmp_path / "short.csv"
    bad.write_text("t,u1,u2\n0,1,2\n0.0005,abc,3\n")
    assert main(["diagnose", str(bad), "--json", str(out), "--quiet"]) == 2
    assert "short.csv:3" in capsys.readouterr().err
    _assert_nothing_written(tmp_path, out, rep)


def test_bad_config_exits_2(flex_recording, tmp_path, capsys):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("format: avis-payload/1\npayload: x\n")
    out = tmp_path / "o.json"
    assert main(["diagnose", str(flex_recording), "--config", str(cfg), "--json", str(out), "--quiet"]) == 2
    assert "bad.yaml" in capsys.readouterr().err
    assert not out.exists()


def test_console_script_runs_as_a_subprocess(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "avis", "diagnose", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "--json" in proc.stdout and "--report" in proc.stdout


def test_unknown_adc_convention_in_the_sidecar_exits_2(flex_recording, tmp_path, capsys):
    import shutil

    import yaml

    csv = tmp_path / "rec.csv"
    shutil.copy(flex_recording, csv)
    meta = yaml.safe_load(flex_recording.with_suffix(".yaml").read_text())
    meta["adc"] = "sigma-delta"
    csv.with_suffix(".yaml").write_text(yaml.safe_dump(meta))
    out = tmp_path / "o.json"
    assert main(["diagnose", str(csv), "--json", str(out), "--quiet"]) == 2
    assert "adc" in capsys.readouterr().err and not out.exists()


def test_json_to_stdout_and_without_json(flex_recording, capsys):
    """``--json -`` puts only the document on stdout (the summary goes to stderr); without
    --json the diagnosis still runs and prints its verdict."""
    import json

    assert main(["diagnose", str(flex_recording), "--json", "-"]) == 0
    out, err = capsys.readouterr()
    doc = json.loads(out)
    assert doc["format"] == "avis-diagnosis/1" and doc["verdict"] in err
    assert main(["diagnose", str(flex_recording)]) == 0
    out, _ = capsys.readouterr()
    assert doc["verdict"] in out and "s)" in out
