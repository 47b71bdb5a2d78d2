"""`avis design` end to end: report, Fig. 13 plot, exit status for failing or refused designs."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from avis.cli.main import main

ROOT = Path(__file__).resolve().parents[2]


def test_design_json_meets_issue_targets(tmp_path, capsys):
    assert main(["design", "--json", "--rate", "2000", "--out", str(tmp_path)]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["ok"] and r["rate_hz"] == 2000.0
    ls = r["designs"]["loop_shaping"]
    t = ls["transmissibility"]
    assert t["peak_db"] <= 3.0 < 20.0 < t["passive_peak_db"]
    assert t["at_30hz_db"] <= t["passive_at_30hz_db"] + 1.0
    assert t["at_100hz_db"] <= t["passive_at_100hz_db"] + 1.0
    for m in ls["loop_at_a_time"]:
        assert m["gain_margin_db"] >= 6.0 and m["phase_margin_deg"] >= 35.0
    assert r["designs"]["pole_placement"]["stable"]
    assert r["designs"]["pole_placement"]["transmissibility"]["peak_db"] < t["passive_peak_db"]
    assert r["designs"]["lqg"]["transmissibility"]["peak_db"] <= 6.0
    for key in ("plot", "plot_loop_gain"):
        png = Path(r[key])
        assert png.parent == tmp_path and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_design_text_in_a_subprocess(tmp_path):
    cfg = ROOT / "config" / "heavy_instrument.yaml"
    out = subprocess.run([sys.executable, "-m", "avis", "design", "--config", str(cfg), "--out", str(tmp_path)],
                         capture_output=True, text=True, check=True).stdout
    for word in ("loop_shaping: OK", "pole_placement: OK", "lqg: OK", "GM", "PM", "spectral radius", "wrote"):
        assert word in out
    assert (tmp_path / "design_heavy_instrument_2000hz_transmissibility.png").exists()


def test_refused_spec_exits_2_naming_the_key(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text((ROOT / "config" / "default.yaml").read_text().replace("bandwidth_hz: 15", "bandwidth_hz: 1200"))
    assert main(["design", "--config", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "controllers.loop_shaping.bandwidth_hz" in err and "bad.yaml:" in err


def test_failing_design_exits_2_with_reason(tmp_path, capsys):
    bad = tmp_path / "hot.yaml"
    text = (ROOT / "config" / "default.yaml").read_text()
    text = text.replace("    bandwidth_hz: 15 ", "    adapt_bandwidth: false\n    bandwidth_hz: 150 ")
    text = text.replace("# rolloff_hz:", "rolloff_hz: 900 #")
    bad.write_text(text)
    assert main(["design", "--config", str(bad), "--json", "--out", str(tmp_path)]) == 2
    r = json.loads(capsys.readouterr().out)
    assert not r["ok"] and not r["designs"]["loop_shaping"]["ok"]
    assert any("margin" in f for f in r["designs"]["loop_shaping"]["failures"])
    assert main(["design", "--config", str(bad), "--out", str(tmp_path)]) == 2
    assert "design 'loop_shaping' failed" in capsys.readouterr().err
