"""`avis design` end to end: report, Fig. 13 plot, exit status for failing or refused designs."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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
    text = (ROOT / "config" / "default.yaml").read_text()
    bad.write_text(re.sub(r"bandwidth_hz: [0-9.]+", "bandwidth_hz: 1200", text))
    assert main(["design", "--config", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "controllers.loop_shaping.bandwidth_hz" in err and "bad.yaml:" in err


def test_failing_design_exits_2_with_reason(tmp_path, capsys):
    bad = tmp_path / "hot.yaml"
    text = (ROOT / "config" / "default.yaml").read_text()
    text = re.sub(r"    bandwidth_hz: [0-9.]+", "    adapt_bandwidth: false\n    bandwidth_hz: 150", text)
    text = re.sub(r"rolloff_hz: [0-9.]+", "rolloff_hz: 900", text)
    bad.write_text(text)
    assert main(["design", "--config", str(bad), "--json", "--out", str(tmp_path)]) == 2
    r = json.loads(capsys.readouterr().out)
    assert not r["ok"] and not r["designs"]["loop_shaping"]["ok"]
    assert any("margin" in f for f in r["designs"]["loop_shaping"]["failures"])
    assert main(["design", "--config", str(bad), "--out", str(tmp_path)]) == 2
    assert "design 'loop_shaping' failed" in capsys.readouterr().err


def test_design_prints_the_objectives_of_the_tuned_default(tmp_path, capsys):
    """config/default.yaml carries the tuner's design: every issue 16 target met, and said."""
    assert main(["design", "--json", "--out", str(tmp_path)]) == 0
    r = json.loads(capsys.readouterr().out)
    o = r["designs"]["loop_shaping"]["objectives"]
    assert all(o["met"].values()), o["met"]
    assert o["peak_db"] <= 0.1 and o["resonance_reduction_db"] >= 30 and o["excess_30hz_db"] <= -3
    assert len(o["robust_spectral_radius"]) == 12 and o["robust_stable"]
    # the LQG's weights are tuned too (controllers/tuning_lqg.py): every target; the seed's pole
    # placement, reported against the same targets, misses some
    assert all(r["designs"]["lqg"]["objectives"]["met"].values())
    assert not all(r["designs"]["pole_placement"]["objectives"]["met"].values())
    # Issue 30: the exact all-loops disk margin where slycot is installed, the bound beside it,
    # and which one the figure is; the H-infinity design is in the report.
    from avis.controllers.disk_margins import slycot_available

    for name in ("loop_shaping", "pole_placement", "lqg"):
        oo = r["designs"][name]["objectives"]
        assert oo["disk_margin_all_method"] == ("exact (control.disk_margins, slycot)" if slycot_available()
                                                else "bound (slycot absent)")
        assert oo["disk_gain_margin_all_bound_db"] <= oo["disk_gain_margin_all_db"] + 1e-6
    assert r["designs"]["hinf"]["ok"] == slycot_available()
    assert main(["design", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "disk margin per loop" in out and "uncertainty set (12 plants): stable on all" in out
    assert "[exact (control.disk_margins, slycot)]" in out or not slycot_available()


def test_write_needs_tune(tmp_path, capsys):
    assert main(["design", "--write", "--out", str(tmp_path)]) == 2
    assert "--write needs --tune" in capsys.readouterr().err


def test_tune_writes_the_payload_file_it_was_given(tmp_path, capsys):
    """A short search (one generation per weight) on a copy of a file without a controllers
    section: the section is added, the file still loads, nothing else in it changed."""
    from avis.config import load_payload
    from avis.controllers.spec import specs_from_config

    src = (ROOT / "config" / "offcentre_optics.yaml").read_text()
    cfg = tmp_path / "p.yaml"
    cfg.write_text(src.split("\ncontrollers:")[0])
    before = cfg.read_text()
    rc = main(["design", "--config", str(cfg), "--tune", "--write", "--generations", "1", "--json",
               "--out", str(tmp_path)])
    r = json.loads(capsys.readouterr().out)
    assert rc in (0, 1) and r["written"] == str(cfg)
    assert rc == (0 if all(r["objectives"]["met"].values()) else 1)
    after = cfg.read_text()
    assert after.startswith(before.rstrip("\n")) and "tuned_for_rate_hz: 2000" in after
    ls = specs_from_config(load_payload(cfg), 2000.0).loop_shaping
    q = r["parameters"]
    assert (ls.bandwidth_hz, ls.lead_zero_hz, ls.lead_pole_hz, ls.rolloff_hz) == (
        q["crossover_hz"], q["lead_zero_hz"], q["lead_pole_hz"], q["rolloff_hz"])
    assert Path(r["plot"]).read_bytes()[:4] == b"\x89PNG"


@settings(max_examples=25, deadline=None)
@given(st.floats(3, 80), st.floats(0.02, 0.5), st.floats(5, 300), st.floats(1.2, 20), st.floats(100, 900),
       st.floats(0.3, 1.2))
def test_written_values_read_back_exactly_and_the_rest_is_kept(fc, fl, fz, ratio, fr, zeta):
    """Into default.yaml's existing block: the rounded values come back from the loader, the
    other lines (observer, lqg, comments) stay as they were, and writing twice changes nothing."""
    import tempfile

    from avis.cli.design import _write_tuned
    from avis.config import load_payload
    from avis.controllers.tuning import LoopShapingParameters

    src = (ROOT / "config" / "default.yaml").read_text()
    q = LoopShapingParameters(fc, fl, fz, fz * ratio, fr, zeta).rounded()
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "x.yaml"
        path.write_text(src)
        _write_tuned(str(path), q, 2000.0)
        once = path.read_text()
        _write_tuned(str(path), q, 2000.0)
        assert path.read_text() == once
        ls = load_payload(path).section("controllers")["loop_shaping"]
    assert (ls["bandwidth_hz"], ls["leak_hz"], ls["lead_zero_hz"], ls["lead_pole_hz"], ls["rolloff_hz"],
            ls["rolloff_damping"]) == (q.crossover_hz, q.leak_hz, q.lead_zero_hz, q.lead_pole_hz, q.rolloff_hz,
                                       q.rolloff_damping)
    keep = [ln for ln in src.splitlines() if not any(k in ln for k in ("bandwidth_hz", "leak_hz", "lead_", "rolloff_",
                                                                      "tuned"))]
    assert [ln for ln in once.splitlines() if ln in keep] == keep
