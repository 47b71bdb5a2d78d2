"""Issue 7's acceptance: concealed-effect recordings from the simulator are diagnosed correctly.

Each recording: 60 s at 2 kHz, random force on all four actuators at three rising levels,
sensor noise and ADC, floor motion, k / ka / Da drifted by up to 4 % (avis.tools.diagnosis.concealed).
Recordings and diagnoses are made once per test session and shared by the tests below.
"""
from __future__ import annotations

import numpy as np
import pytest

from avis.config import load_payload
from avis.tools.diagnosis.concealed import CONCEALED, MAIN, generate
from avis.tools.diagnosis.effects import FIT_MODELS
from avis.tools.diagnosis.diagnose import diagnose

SEED = 1
_CACHE: dict[str, tuple] = {}


@pytest.fixture(scope="session")
def diagnosed(tmp_path_factory):
    cfg = load_payload()
    folder = tmp_path_factory.mktemp("concealed")

    def get(case: str):
        if case not in _CACHE:
            g = generate(case, folder, SEED, cfg)
            _CACHE[case] = (g, diagnose(g.path, cfg.table).json)
        return _CACHE[case]

    return get


def _truth_parameters(truth: dict) -> dict:
    return truth["table"]


@pytest.mark.parametrize("case", list(CONCEALED))
def test_concealed_effect_is_the_top_finding(diagnosed, case):
    g, doc = diagnosed(case)
    assert doc["findings"], f"{case}: nothing found; verdict: {doc['verdict']}"
    top = doc["findings"][0]
    assert top["effect"] == case, doc["verdict"]
    want = CONCEALED[case]
    assert top["channel"] == want.get("channel")
    key = MAIN[case]
    got = top["parameters"][key]["value"]
    tol = 0.20 if FIT_MODELS[case].nonlinear else 0.15
    assert abs(got - want[key]) <= tol * abs(want[key]), f"{case}: {key} = {got}, true {want[key]}"
    assert top["parameters"][key]["std"] > 0
    r = doc["residual"]
    assert r["final"] <= 1.5 * r["noise_floor"]
    assert r["final"] < r["parameters_updated"] <= r["nominal"] * 1.001
    assert top["residual_after"] < top["residual_before"]


def test_clean_recording_gives_no_finding_and_updated_parameters(diagnosed):
    g, doc = diagnosed("clean")
    assert doc["findings"] == [], doc["verdict"]
    truth = _truth_parameters(g.truth)
    for key, true in (("spring_stiffness_N_per_m", np.mean(truth["spring_stiffness_N_per_m"])),
                      ("actuator_stiffness_N_per_m", truth["actuator_stiffness_N_per_m"]),
                      ("actuator_damping_Ns_per_m", truth["actuator_damping_Ns_per_m"])):
        par = doc["parameters"][key]
        # Updated towards the truth, within 1 % (the drift is up to 4 %).
        assert abs(par["updated"] - true) < 0.01 * true, (key, par, true)
        assert par["std"] > 0
    assert doc["residual"]["final"] <= 1.5 * doc["residual"]["noise_floor"]


def test_wrong_payload_mass_is_a_parameter_error_not_missing_physics(diagnosed):
    g, doc = diagnosed("mass")
    assert doc["findings"] == [], doc["verdict"]
    errors = {e["parameter"]: e for e in doc["parameter_errors"]}
    assert "mass_kg" in errors
    true_mass = g.truth["table"]["mass_kg"]
    assert abs(doc["parameters"]["mass_kg"]["updated"] - true_mass) < 0.01 * true_mass
    assert doc["residual"]["final"] <= 1.5 * doc["residual"]["noise_floor"]
    assert "mass_kg" in doc["verdict"]


def test_localisation_points_at_the_twist_for_a_flexible_plate(diagnosed):
    _, doc = diagnosed("plate_flex")
    top = doc["mismatch"][0]
    assert top["where"] == "twist"
    assert top["band_hz"][0] <= CONCEALED["plate_flex"]["frequency_hz"] <= top["band_hz"][1] or top["band_hz"][0] >= 100


def test_nonlinear_effect_shows_as_level_dependence(diagnosed):
    _, doc = diagnosed("cubic_stiffness")
    lv = doc["levels"]
    assert len(lv) == 3
    assert lv[0]["force_rms_N"] < lv[1]["force_rms_N"] < lv[2]["force_rms_N"]
    # Spring deflection grows with the force (what the equivalent linearisation uses).
    d = [np.mean(x["spring_deflection_rms_m"]) for x in lv]
    assert d[0] < d[1] < d[2]


@pytest.mark.parametrize("case", ["clean", "sensor_gain", "plate_flex"])
def test_uncorrelated_floor_motion_hides_nothing_and_invents_nothing(tmp_path, case):
    """A real floor does not move rigidly. Ten times the default floor level, independent under
    each spring (uncorrelated, not the default's common motion): the diagnosis still finds the
    effects that show mainly in the twist combination, and a clean recording stays clean. (The
    twist of a rigid plate is zero whatever the floor does, seed-notes item 5: four points of a
    plane; measured here, its rms stays at the sensor noise, 5e-5 m/s^2. The floor reaches it
    only through the plate's flex, the plate_flex case.)"""
    from avis.drivers.sim.settings import FloorSettings

    cfg = load_payload()
    g = generate(case, tmp_path, SEED, cfg, floor=FloorSettings(pattern="independent", level_m_per_s2_rms=0.1))
    doc = diagnose(g.path, cfg.table).json
    if case == "clean":
        assert not doc["findings"], doc["verdict"]
        return
    top = doc["findings"][0]
    assert top["effect"] == case and top["channel"] == CONCEALED[case].get("channel"), doc["verdict"]
    key = MAIN[case]
    assert abs(top["parameters"][key]["value"] - CONCEALED[case][key]) <= 0.15 * abs(CONCEALED[case][key])
