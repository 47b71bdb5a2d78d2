"""`avis model` end to end, and the README's quick start matching .ci/run."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from avis.cli.main import main

ROOT = Path(__file__).resolve().parents[2]


def test_model_json_reports_modes_deflection_and_plot(tmp_path, capsys):
    assert main(["model", "--json", "--out", str(tmp_path)]) == 0
    report = json.loads(capsys.readouterr().out)
    hz = [m["undamped_hz"] for m in report["modes"]]
    assert hz == pytest.approx([9.13, 10.75, 12.23], abs=0.02)
    # static deflection m g / (4 k) = 19.274 * 9.80665 / (4 * 6958) = 6.79 mm
    assert report["springs"]["static_deflection_mm"] == pytest.approx([6.791] * 4, abs=1e-3)
    assert report["transmissibility"]["peak_db"] == pytest.approx(22.8, abs=0.5)
    png = Path(report["plot"])
    assert png.parent == tmp_path and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_model_text_output_in_a_subprocess(tmp_path):
    cfg = ROOT / "config" / "offcentre_optics.yaml"
    out = subprocess.run([sys.executable, "-m", "avis", "model", "--config", str(cfg), "--out", str(tmp_path)],
                         capture_output=True, text=True, check=True).stdout
    assert "offcentre_optics" in out and "heave" in out and "wrote" in out
    assert (tmp_path / "model_offcentre_optics_transmissibility.png").exists()


def test_bad_config_exits_2_with_file_line_key(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text((ROOT / "config" / "default.yaml").read_text().replace("mass_kg: 19.274", "mass_kg: -1"))
    assert main(["model", "--config", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert re.search(rf"{re.escape(str(bad))}:\d+: key 'mass.mass_kg'", err)


def test_readme_second_quick_start_command_is_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```(?:sh|bash)?\n(.*?)```", readme.split("## Quick start", 1)[1], re.S)
    commands = [ln for ln in blocks[0].splitlines() if ln.strip() and not ln.startswith("#")]
    assert len(commands) == 2, commands
    assert commands[1].strip() in (ROOT / ".ci" / "run").read_text()
