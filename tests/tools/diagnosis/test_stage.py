"""Stage diagnosis (tools/diagnosis/stage.py) on recordings generated in closed loop (tests/tools/stage_data.py):
each friction or offset is named with its parameters within 5 %, the clean stage stays clean, and the held-out
force and position errors are in the document."""
from __future__ import annotations

import json

import pytest

from avis.cli.main import main
from avis.config import load_rig
from avis.tools.diagnosis.diagnose import DiagnosisError, diagnose_rig
import numpy as np

from tests.tools.stage_data import (DAMPING, FORCE_NOISE, FS, GAIN, MASS, QUANTUM, write_stage_file,
                                  write_stage_recording)

CASES = {
    "clean": ({}, [], {}),
    "viscous_coulomb": ({"coulomb_N": 3.0}, ["coulomb_friction"], {"force_N": 3.0}),
    "asymmetric_coulomb": ({"coulomb_N": 2.25, "coulomb_asymmetry_N": 0.75}, ["coulomb_friction", "coulomb_asymmetry"],
                           {"force_N": 2.25, "forward_N": 3.0, "backward_N": 1.5}),
    "offset": ({"offset_N": 1.5}, ["force_offset"], {"offset_N": 1.5}),
}


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return load_rig(write_stage_file(tmp_path_factory.mktemp("stage") / "stage.yaml"))


@pytest.mark.parametrize("case", sorted(CASES))
def test_closed_loop_stage_is_named_right(case, rig, tmp_path):
    effects, names, values = CASES[case]
    doc = diagnose_rig(write_stage_recording(tmp_path / f"{case}.csv", **effects), rig).json
    assert [f["effect"] for f in doc["findings"]] == names, doc["verdict"]
    found = {k: v["value"] for f in doc["findings"] for k, v in f["parameters"].items()}
    for key, value in values.items():
        assert found[key] == pytest.approx(value, rel=0.05), key
    p = doc["parameters"]
    assert p["mass_kg"]["final"] == pytest.approx(MASS, rel=0.05)  # nominal 25 % off
    assert p["damping_Ns_per_m"]["final"] == pytest.approx(DAMPING, rel=0.05)
    assert doc["fit_method"].startswith("instrumental")
    assert doc["controller_check"]["ok"] and doc["controller_check"]["relative_rms"] < 1e-4  # the loop that ran (CSV round-off)
    held = doc["held_out"]
    # The exact model's held-out force error is the noise alone: the force noise averaged over the two
    # samples around each one, (n_(k-1) + n_k) / 2g, and the encoder's quantisation twice differentiated
    # (variance 6 q^2 / 12 fs^4) times m / g: 0.0255 units here.
    floor = np.sqrt((FORCE_NOISE / GAIN) ** 2 / 2 + 6 * QUANTUM**2 / 12 * FS**4 * (MASS / GAIN) ** 2)
    assert held["force"]["final"]["rms"] == pytest.approx(floor, rel=0.05)
    # The final model predicts the held-out force better than the nominal one and at least as well as the linear one.
    assert held["force"]["final"]["nrmse"] < held["force"]["nominal"]["nrmse"]
    assert held["force"]["final"]["rms"] <= held["force"]["updated_linear"]["rms"] * (1 + 1e-9)
    # Simulated in its loop from the reference, the final model follows the stage to the force noise's
    # own effect (about 1.2 um here), far below the servo error whenever friction or an offset drives it.
    pos = held["position"]
    assert pos["final"]["rms_m"] < 1.5e-6
    if names:
        assert pos["final"]["rms_m"] < 0.2 * pos["updated_linear"]["rms_m"]
    assert "Held-out force" in doc["verdict"] and "um rms" in doc["verdict"]


def test_a_misstated_controller_is_said_and_the_fit_stays_right(tmp_path):
    """kp 30 % low and kd 50 % high in the rig file: the instruments (from the reference alone) keep the fit
    consistent; the loop simulated is not the one that ran, and the document says so."""
    from tests.tools.stage_data import KD, KP, STAGE_YAML

    wrong = tmp_path / "wrong.yaml"
    wrong.write_text(STAGE_YAML.format(m=2.5, d=10.0, g=GAIN, kp=0.7 * KP, kd=1.5 * KD), encoding="utf-8")
    doc = diagnose_rig(write_stage_recording(tmp_path / "c.csv", coulomb_N=3.0), load_rig(wrong)).json
    assert [f["effect"] for f in doc["findings"]] == ["coulomb_friction"]
    assert doc["findings"][0]["parameters"]["force_N"]["value"] == pytest.approx(3.0, rel=0.05)
    assert doc["parameters"]["mass_kg"]["final"] == pytest.approx(MASS, rel=0.05)
    assert not doc["controller_check"]["ok"] and doc["controller_check"]["relative_rms"] > 0.1
    assert "does not reproduce" in doc["verdict"]


def test_a_weighed_mass_and_a_fitted_gain(tmp_path):
    """fit: [D, gain] with m weighed: the instrument of the gain's column is the simulated controller output."""
    from tests.tools.stage_data import KD, KP, STAGE_YAML

    path = tmp_path / "gain.yaml"
    path.write_text(STAGE_YAML.format(m=MASS, d=10.0, g=0.8 * GAIN, kp=KP, kd=KD).replace("fit: [m, D]", "fit: [D, gain]"),
                    encoding="utf-8")
    doc = diagnose_rig(write_stage_recording(tmp_path / "o.csv", offset_N=1.5), load_rig(path)).json
    assert [f["effect"] for f in doc["findings"]] == ["force_offset"]
    assert doc["findings"][0]["parameters"]["offset_N"]["value"] == pytest.approx(1.5, rel=0.05)
    assert doc["parameters"]["input_gain_N_per_unit"]["final"] == pytest.approx(GAIN, rel=0.01)
    assert doc["parameters"]["damping_Ns_per_m"]["final"] == pytest.approx(DAMPING, rel=0.05)


def test_without_a_reference_the_least_squares_fit_is_said(rig, tmp_path):
    rec = write_stage_recording(tmp_path / "noref.csv", 20.0, with_reference=False, coulomb_N=3.0)
    doc = diagnose_rig(rec, rig).json
    assert doc["fit_method"].startswith("least-squares") and doc["held_out"]["position"] is None
    assert "biased" in doc["verdict"] and doc["notes"]
    assert [f["effect"] for f in doc["findings"]][:1] == ["coulomb_friction"]


def test_stage_through_the_cli(rig, tmp_path, capsys):
    rec = write_stage_recording(tmp_path / "cli.csv", 20.0, coulomb_N=3.0)
    out = tmp_path / "diag.json"
    assert main(["diagnose", str(rec), "--config", str(rig.path), "--json", str(out), "--report", str(tmp_path / "rep"),
                 "--report-format", "md"]) == 0
    doc = json.loads(out.read_text())
    assert doc["rig_kind"] == "stage" and doc["final_model"]["format"] == "avis-stage-model/1"
    assert "coulomb_friction" in capsys.readouterr().out
    md = (tmp_path / "rep" / "index.md").read_text()
    assert "Held-out errors" in md and "force error rms" in md and "position error rms" in md
    assert "um" in md and "coulomb_friction: dry friction" in md
    with pytest.raises(DiagnosisError, match="not available for a stage"):
        diagnose_rig(rec, rig, validate=rec)
    assert main(["identify", str(rec), "--config", str(rig.path)]) != 0
    assert "closed loop" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 3, 4, 5])
def test_stage_sweep_over_seeds_names_each_case_right(seed, rig, tmp_path):
    """Four more seeds (reference and noise) of every case, and a viscous asymmetry (D 11 forward, 5 backward):
    named right every time, nothing more; the friction and offset within 5 %, the asymmetry of the
    viscous friction named (its value scatters with D's, up to 15 % in a trial)."""
    cases = dict(CASES, viscous_asymmetry=({"damping_asymmetry_Ns_per_m": 3.0}, ["viscous_asymmetry"], {}))
    for case, (effects, names, values) in cases.items():
        doc = diagnose_rig(write_stage_recording(tmp_path / f"{case}.csv", seed=seed, **effects), rig).json
        assert [f["effect"] for f in doc["findings"]] == names, (case, doc["verdict"])
        found = {k: v["value"] for f in doc["findings"] for k, v in f["parameters"].items()}
        for key, value in values.items():
            assert found[key] == pytest.approx(value, rel=0.05), (case, key)
        assert doc["parameters"]["mass_kg"]["final"] == pytest.approx(MASS, rel=0.02)
        assert doc["parameters"]["damping_Ns_per_m"]["final"] == pytest.approx(DAMPING, rel=0.06)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_another_stage_moved_point_to_point_is_named_right(seed, tmp_path):
    """The same rules on a different stage, not the one the defaults were tried on: 0.5 kg, g = 2 N/unit,
    a 40 Hz loop at 2 kHz, a 50 nm encoder, 0.05 N force noise, sharper friction (v_s = 1 mm/s) and
    point-to-point moves with dwells; the rig file's m 20 % light and D 30 % high."""
    from avis.config import parse_rig
    from avis.recording import write_recording
    from avis.tools.identification.stage_fit import Loop, StageModel, simulate_loop
    from tests.tools.stage_data import STAGE_YAML, point_to_point

    fs, m, d, g = 2000.0, 0.5, 3.0, 2.0
    w = 2 * np.pi * 40
    kp, kd = m * w * w / g, 2 * 0.7 * w * m / g
    rig = parse_rig(STAGE_YAML.format(m=0.8 * m, d=1.3 * d, g=g, kp=kp, kd=kd), str(tmp_path / "p2p.yaml"))
    cases = {"clean": ({}, [], {}), "coulomb": ({"coulomb_N": 0.8}, ["coulomb_friction"], {"force_N": 0.8}),
             "asymmetric": ({"coulomb_N": 0.6, "coulomb_asymmetry_N": 0.2}, ["coulomb_friction", "coulomb_asymmetry"],
                            {"forward_N": 0.8, "backward_N": 0.4}),
             "offset": ({"offset_N": 0.4}, ["force_offset"], {"offset_N": 0.4})}
    for case, (effects, names, values) in cases.items():
        r = point_to_point(30, fs, seed)
        noise = 0.05 * np.random.default_rng(seed + 9).standard_normal(r.size)
        run = simulate_loop(StageModel(m, d, g, friction_velocity_m_per_s=1e-3, **effects), Loop(kp, kd), r, fs,
                            substeps=20, force_noise=noise, quantum_m=5e-8)
        rec = write_recording(tmp_path / f"{case}.csv", ["t", "u1", "x1", "r1"],
                              np.column_stack([np.arange(r.size) / fs, run.u, run.x_read, r]), fs, {})
        doc = diagnose_rig(rec, rig).json
        assert [f["effect"] for f in doc["findings"]] == names, (case, doc["verdict"])
        found = {k: v["value"] for f in doc["findings"] for k, v in f["parameters"].items()}
        for key, value in values.items():
            assert found[key] == pytest.approx(value, rel=0.05), (case, key)
        assert doc["parameters"]["mass_kg"]["final"] == pytest.approx(m, rel=0.02)
        assert doc["parameters"]["damping_Ns_per_m"]["final"] == pytest.approx(d, rel=0.05)
        assert doc["held_out"]["position"]["final"]["rms_m"] < 0.1 * doc["held_out"]["position"]["servo_error_rms_m"]
