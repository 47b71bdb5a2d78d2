"""End-to-end tests of ``avis identify`` on recordings of the simulated plant (avis.drivers.sim)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.cli.main import main
from avis.config import default_config_path, load_payload
from avis.drivers.sim import SimSettings, TrueParameters
from avis.drivers.sim.recording import Excitation, simulate_recording
from avis.recording import read_recording

from tests.identify_data import simulate_table, write_sim_recording

PRE_UPDATE = {"k": 7282.0, "ka": 10200.0, "Da": 20.7}
HEAVY = Path(default_config_path()).with_name("heavy_instrument.yaml")


def _record(path: Path, cfg, truth: dict[str, float], seed: int, duration_s: float = 60.0, floor_rms: float = 0.01,
            **exc) -> Path:
    settings = SimSettings.from_config(cfg)
    settings = settings.with_(
        truth=TrueParameters(spring_stiffness_N_per_m=truth.get("k"), actuator_stiffness_N_per_m=truth.get("ka"),
                             actuator_damping_Ns_per_m=truth.get("Da")),
        floor=settings.floor.__class__(kind="random", level_m_per_s2_rms=floor_rms),
        noise_m_per_s2_rms=1e-3)
    return simulate_recording(cfg, settings, duration_s, 2000.0, Excitation(**exc), seed, path)


@pytest.fixture(scope="module")
def pre_update_recording(tmp_path_factory):
    """The seed's pre-update table, noisy sensors, moving floor."""
    return _record(tmp_path_factory.mktemp("rec") / "pre.csv", load_payload(), PRE_UPDATE, seed=5)


def _identify(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(["identify", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_recovers_the_pre_update_values_from_a_sim_recording(pre_update_recording, tmp_path, capsys):
    """Issue 6, first criterion, through the command line and the sim driver's recording."""
    out_json = tmp_path / "id.json"
    rc, out, err = _identify(capsys, str(pre_update_recording), "--json", str(out_json))
    assert rc == 0, err
    doc = json.loads(out_json.read_text())
    assert doc["format"] == "avis-identify/1"
    for name, true in PRE_UPDATE.items():
        p = doc["parameters"][name]
        assert abs(p["updated"] - true) / true < 0.02, (name, p)
        assert abs(p["updated"] - true) < 3 * p["std"], (name, p)
        assert p["start"] == {"k": 6958.0, "ka": 8902.0, "Da": 20.0}[name]
    assert doc["residual"]["after"] < 0.5 * doc["residual"]["before"]
    assert np.asarray(doc["residual"]["per_frf_after"]).shape == (4, 4)
    assert doc["transmissibility"]["peak_hz"] == pytest.approx(9.6, abs=0.5)
    assert "k (spring_stiffness_N_per_m)" in out and "misfit" in out


def test_write_config_is_accepted_by_load_payload_and_keeps_comments(pre_update_recording, tmp_path, capsys):
    new = tmp_path / "updated.yaml"
    rc, _, err = _identify(capsys, str(pre_update_recording), "--write-config", str(new), "--json", "-")
    assert rc == 0, err
    text = new.read_text()
    original = default_config_path().read_text()
    cfg = load_payload(new)
    assert cfg.table.mean_spring_stiffness_N_per_m == pytest.approx(7282.0, rel=0.02)
    assert cfg.table.actuator_stiffness_N_per_m == pytest.approx(10200.0, rel=0.02)
    assert cfg.table.actuator_damping_Ns_per_m == pytest.approx(20.7, rel=0.02)
    # Comments and untouched keys survive; the changed lines say what they were.
    for line in original.splitlines():
        if line.strip().startswith("#") or "L1_m" in line or "force_limit_N" in line:
            assert line in text
    assert "(was 6958; avis identify)" in text
    assert text.startswith("# Updated by avis identify from")
    # Starting from the updated file, a second identification changes almost nothing.
    rc, _, err = _identify(capsys, str(pre_update_recording), "--config", str(new), "--json", str(tmp_path / "b.json"))
    assert rc == 0, err
    again = json.loads((tmp_path / "b.json").read_text())
    for name in PRE_UPDATE:
        p = again["parameters"][name]
        assert abs(p["updated"] - p["start"]) < 0.5 * p["std"] + 1e-6 * p["start"]


@pytest.mark.slow  # ~12 s of matplotlib; tests/tools/plots/test_identification_report.py checks the plots quickly
def test_report_writes_readable_plots(pre_update_recording, tmp_path, capsys):
    rep = tmp_path / "report"
    rc, _, err = _identify(capsys, str(pre_update_recording), "--report", str(rep), "--params", "k,ka,Da,m")
    assert rc == 0, err
    for name in ("fig12_style.png", "frf_magnitude.png", "frf_phase.png", "coherence.png", "misfit.png",
                 "transmissibility.png", "index.html"):
        assert (rep / name).stat().st_size > 1000, name
    index = (rep / "index.html").read_text()
    assert index.count("data:image/png;base64,") == 6 and "<td>m</td>" in index


def test_uff_round_trip_through_the_command(pre_update_recording, tmp_path, capsys):
    uff = tmp_path / "frf.uff"
    rc, _, err = _identify(capsys, str(pre_update_recording), "--uff-out", str(uff), "--json", str(tmp_path / "a.json"))
    assert rc == 0, err
    rc, _, err = _identify(capsys, str(uff), "--json", str(tmp_path / "u.json"))
    assert rc == 0, err
    a = json.loads((tmp_path / "a.json").read_text())["parameters"]
    u = json.loads((tmp_path / "u.json").read_text())["parameters"]
    for name in PRE_UPDATE:
        assert u[name]["updated"] == pytest.approx(a[name]["updated"], rel=0.005)


def test_logarithmic_spring_law_is_scaled_consistently(tmp_path, capsys):
    """Heavy payload (logarithmic law): updating k scales stiffness and slope together, so the
    rewritten file gives the updated working-point stiffness."""
    cfg = load_payload(HEAVY)
    k0 = cfg.table.mean_spring_stiffness_N_per_m
    rec = _record(tmp_path / "heavy.csv", cfg, {"k": 1.05 * cfg.section("springs")["stiffness_N_per_m"]}, seed=6,
                  duration_s=40.0)
    new = tmp_path / "heavy_updated.yaml"
    rc, _, err = _identify(capsys, str(rec), "--config", str(HEAVY), "--write-config", str(new), "--params", "k")
    assert rc == 0, err
    upd = load_payload(new)
    raw = yaml.safe_load(new.read_text())
    assert raw["springs"]["law"] == "logarithmic"
    assert raw["springs"]["slope_N_per_m"] == pytest.approx(2500 * upd.table.mean_spring_stiffness_N_per_m / k0, rel=1e-3)
    truth = read_recording(rec).meta["truth"]["table"]["spring_stiffness_N_per_m"]
    assert upd.table.mean_spring_stiffness_N_per_m == pytest.approx(np.mean(truth), rel=0.01)


def _bad_recording(tmp_path: Path, source: Path, edit) -> Path:
    lines = source.read_text().splitlines()[:3000]
    lines = edit(lines)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    (tmp_path / "bad.yaml").write_text(source.with_suffix(".yaml").read_text())
    return bad


def test_bad_recordings_are_refused_naming_file_line_and_column(pre_update_recording, tmp_path, capsys):
    def nan_cell(lines):
        cells = lines[100].split(",")
        cells[6] = "nan"
        lines[100] = ",".join(cells)
        return lines

    bad = _bad_recording(tmp_path, pre_update_recording, nan_cell)
    rc, _, err = _identify(capsys, str(bad))
    assert rc == 2
    assert f"{bad}:101: column 'y2'" in err and "non-finite" in err


def test_idle_actuator_and_missing_columns_are_refused(tmp_path, capsys):
    cfg = load_payload()
    rec = _record(tmp_path / "quiet.csv", cfg, {}, seed=7, duration_s=20.0, kind="none")
    rc, _, err = _identify(capsys, str(rec))
    assert rc == 2 and "carry no excitation" in err and "quiet.csv" in err
    rc, _, err = _identify(capsys, str(tmp_path / "nowhere.csv"))
    assert rc == 2 and "nowhere.csv: cannot read" in err
    junk = tmp_path / "junk.uff"
    junk.write_text("nothing\n")
    rc, _, err = _identify(capsys, str(junk))
    assert rc == 2 and "junk.uff" in err


def test_unknown_parameter_is_a_clean_error(pre_update_recording, capsys):
    rc, _, err = _identify(capsys, str(pre_update_recording), "--params", "k,zeta")
    assert rc == 2 and "unknown updating parameter 'zeta'" in err


def test_console_script_runs(pre_update_recording, tmp_path):
    """The real entry point in a subprocess (what a user types)."""
    exe = Path(sys.executable).with_name("avis")
    proc = subprocess.run([str(exe), "identify", str(pre_update_recording), "--json", "-"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["parameters"]["ka"]["updated"] == pytest.approx(10200.0, rel=0.02)


def test_closed_loop_recording_without_excitation_columns_is_refused(tmp_path, capsys):
    """Feedback correlates u with the sensor noise: without e1..e4 the H1 would be biased."""
    sim = simulate_table(load_payload().table, 10.0, 2000.0, seed=8)
    path = write_sim_recording(tmp_path / "cl.csv", sim, prefixes=("u", "y"),
                               meta={"mode": "closed_loop", "controller": "loop_shaping"})
    rc, _, err = _identify(capsys, str(path))
    assert rc == 2 and "closed-loop recording without e1..e4" in err and "cl.csv" in err


@settings(max_examples=25, deadline=None)
@given(k=st.floats(1000.0, 50000.0), ka=st.floats(0.0, 50000.0), Da=st.floats(0.0, 200.0), m=st.floats(5.0, 80.0),
       cx=st.floats(-0.1, 0.1), cfg_name=st.sampled_from(["default.yaml", "heavy_instrument.yaml", "offcentre_optics.yaml"]))
def test_rewritten_payload_text_loads_with_the_new_values_property(k, ka, Da, m, cx, cfg_name):
    """Property of the YAML rewriting: any values put in come out of load/parse (6 digits),
    keys missing from the file (com_x_m) are inserted in their section, comments survive."""
    from avis.config import ConfigError, parse_payload
    from avis.config.rewrite import updated_payload_text

    cfg = load_payload(Path(default_config_path()).with_name(cfg_name))
    changes = {"springs.stiffness_N_per_m": k, "actuators.stiffness_N_per_m": ka, "actuators.damping_Ns_per_m": Da,
               "mass.mass_kg": m, "mass.com_x_m": cx}
    text = updated_payload_text(cfg, changes, "test")
    try:
        new = parse_payload(text, "new.yaml")
    except ConfigError as exc:  # a physically impossible combination must fail in validation, by name
        assert "new.yaml" in str(exc)
        return
    got = yaml.safe_load(text)
    assert got["springs"]["stiffness_N_per_m"] == pytest.approx(k, rel=1e-5)
    assert got["actuators"]["stiffness_N_per_m"] == pytest.approx(ka, rel=1e-5, abs=1e-9)
    assert got["actuators"]["damping_Ns_per_m"] == pytest.approx(Da, rel=1e-5, abs=1e-9)
    assert new.table.mass_kg == pytest.approx(m, rel=1e-5) and new.table.com_x_m == pytest.approx(cx, rel=1e-5, abs=1e-9)
    original = Path(cfg.path).read_text().splitlines()
    assert sum(line.strip().startswith("#") for line in text.splitlines()) >= sum(
        line.strip().startswith("#") for line in original)


def test_a_converter_latency_is_fitted_not_refused(tmp_path, capsys):
    """Issue 17: readings 2 samples late (a sigma-delta converter's latency), unstated. Held at 0
    the sampled model cannot explain the phase and the checks refuse the fit; fitted jointly, the
    offset and k, ka, Da come out right and the JSON reports the chain."""
    from avis.drivers.sim.settings import effect_from_mapping

    cfg = load_payload()
    settings = SimSettings.from_config(cfg)
    settings = settings.with_(
        truth=TrueParameters(spring_stiffness_N_per_m=PRE_UPDATE["k"], actuator_stiffness_N_per_m=PRE_UPDATE["ka"],
                             actuator_damping_Ns_per_m=PRE_UPDATE["Da"]),
        noise_m_per_s2_rms=1e-3, effects=(effect_from_mapping("sampling_offset", {"offset_samples": 2.0}),))
    rec = simulate_recording(cfg, settings, 60.0, 2000.0, Excitation(), 9, tmp_path / "late.csv")
    held = tmp_path / "held.json"
    rc, out, err = _identify(capsys, str(rec), "--timing-offset", "0", "--json", str(held))
    assert rc == 0, err
    doc = json.loads(held.read_text())
    assert doc["failed_checks"] and doc["timing_offset_samples"]["fitted"] is False
    fitted = tmp_path / "fit.json"
    rc, out, err = _identify(capsys, str(rec), "--json", str(fitted))
    assert rc == 0, err
    doc = json.loads(fitted.read_text())
    off = doc["timing_offset_samples"]
    assert off["fitted"] is True and off["value"] == pytest.approx(2.0, abs=0.02)
    assert doc["failed_checks"] == [], doc["failed_checks"]
    for name, true in PRE_UPDATE.items():
        assert doc["parameters"][name]["updated"] == pytest.approx(true, rel=0.02), name
    assert "timing offset +2.0" in out


def test_a_stated_timing_offset_is_held(pre_update_recording, tmp_path, capsys):
    out_json = tmp_path / "id.json"
    rc, out, err = _identify(capsys, str(pre_update_recording), "--timing-offset", "0.0", "--json", str(out_json))
    assert rc == 0, err
    off = json.loads(out_json.read_text())["timing_offset_samples"]
    assert off == {"start": 0.0, "value": 0.0, "std": 0.0, "fitted": False}
    assert "(held)" in out
    with pytest.raises(SystemExit) as exc:  # argparse's usage error, status 2
        _identify(capsys, str(pre_update_recording), "--timing-offset", "late")
    assert exc.value.code == 2 and "samples or 'fit'" in capsys.readouterr().err
