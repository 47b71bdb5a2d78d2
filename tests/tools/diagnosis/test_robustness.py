"""Robustness of the diagnosis to the excitation and the noise, not tuned to them (issue 17).

The issue's tester generated recordings with band-limited instead of white force, 5 x the
floor motion and 20 x the sensor noise. The same conditions from this project's simulator
(time domain, its own discretisation) under a few measurement chains, none stated: clean data
name nothing but the chain, with its values; two effects well above that noise are still
named with their parameters; the final residual is at the noise floor.
"""
from __future__ import annotations

import pytest

from avis.config import load_payload
from avis.drivers.sim.settings import FloorSettings
from avis.plant.effects import MEASUREMENT_EFFECTS
from avis.tools.diagnosis.concealed import CHAINS, CONCEALED, MAIN, generate
from avis.tools.diagnosis.diagnose import diagnose

#: Force band [Hz] (a shaker amplifier's or a DAQ generator's), floor and sensor noise.
BAND_HZ = (1.0, 400.0)
FLOOR = FloorSettings(level_m_per_s2_rms=0.05)  # 5 x the simulator's default
NOISE = 2e-3  # 20 x the payload's accelerometer noise
CHAIN_CASES = ("offset-0.5", "offset+5", "offset+2+aa700")


def _run(tmp_path, case: str, chain: str, seed: int = 3):
    cfg = load_payload()
    g = generate(case, tmp_path, seed, cfg, chain=CHAINS[chain], state_chain=False, floor=FLOOR,
                 band_hz=BAND_HZ, noise_m_per_s2_rms=NOISE)
    return diagnose(g.path, cfg.table).json


def _chain_right(doc, chain: str) -> None:
    want = {"adc": "integrating", "timing_offset_samples": 0.0, "antialias_hz": None} | CHAINS[chain]
    m = doc["measurement"]
    assert m["adc"] == want["adc"], doc["verdict"]
    assert m["timing_offset_samples"]["value"] == pytest.approx(want["timing_offset_samples"], abs=0.03), doc["verdict"]
    if want["antialias_hz"] is None:
        assert m["antialias_hz"] is None, doc["verdict"]
    else:
        assert m["antialias_hz"] == pytest.approx(want["antialias_hz"], rel=0.05), doc["verdict"]
        assert m["antialias_order"] == want["antialias_order"], doc["verdict"]


@pytest.mark.slow
@pytest.mark.parametrize("chain", CHAIN_CASES)
def test_clean_names_only_the_chain_under_loud_noise_and_band_limited_force(tmp_path, chain):
    doc = _run(tmp_path, "clean", chain)
    _chain_right(doc, chain)
    assert [f["effect"] for f in doc["findings"] if f["effect"] not in MEASUREMENT_EFFECTS] == [], doc["verdict"]
    assert doc["unexplained"] == [], doc["verdict"]
    r = doc["residual"]
    assert r["final"] <= 1.5 * r["noise_floor"], doc["verdict"]


@pytest.mark.slow
@pytest.mark.parametrize("case,chain", [("payload_resonance", "offset-0.5"), ("plate_flex", "offset+2+aa700")])
def test_effects_well_above_the_noise_are_still_named(tmp_path, case, chain):
    doc = _run(tmp_path, case, chain)
    _chain_right(doc, chain)
    phys = [f for f in doc["findings"] if f["effect"] not in MEASUREMENT_EFFECTS]
    assert phys and phys[0]["effect"] == case, doc["verdict"]
    key = MAIN[case]
    assert phys[0]["parameters"][key]["value"] == pytest.approx(CONCEALED[case][key], rel=0.05), doc["verdict"]
    r = doc["residual"]
    assert r["final"] <= 1.5 * r["noise_floor"], doc["verdict"]
