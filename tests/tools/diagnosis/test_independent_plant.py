"""The diagnosis and identification on recordings from a plant model avis did not write.

tests/independent_plant.py builds the table from the seed paper alone (its own geometry, its own
integration on a finer grid, its own acquisition), with band-limited force, five times the
simulator's floor motion and twenty times its sensor noise. Passing here means the tools follow
the physics, not the simulator's conventions.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from avis.config import load_payload
from avis.errors import InputError
from avis.tools.diagnosis.diagnose import diagnose
from tests.independent_plant import generate

CONFIG = Path(__file__).resolve().parents[3] / "config" / "default.yaml"
TRUE_K = 6958.0 * 1.05  # the "k +5 %" recording's spring


@pytest.fixture(scope="module")
def table():
    return load_payload(CONFIG).table


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    root = tmp_path_factory.mktemp("independent")
    made: dict[str, Path] = {}

    def get(name: str, **kw) -> Path:
        if name not in made:
            made[name] = generate(root / f"{name}.csv", T=45.0, **kw)
        return made[name]

    return get


def _clean_verdict(doc: dict) -> None:
    assert doc["findings"] == [], [f["effect"] for f in doc["findings"]]
    assert doc["unexplained"] == []
    r = doc["residual"]
    assert r["final"] <= 1.5 * r["noise_floor"], r


def test_clean_recording_names_nothing(recordings, table):
    doc = diagnose(recordings("clean", seed=21), table).json
    _clean_verdict(doc)
    m = doc["measurement"]
    assert m["adc"] == "integrating"
    assert abs(m["timing_offset_samples"]["value"]) < 0.1
    assert m["antialias_hz"] is None


def test_a_stiffness_error_is_a_parameter_update(recordings, table):
    doc = diagnose(recordings("kplus", seed=22, truth={"k": TRUE_K}), table).json
    _clean_verdict(doc)
    k = doc["parameters"]["spring_stiffness_N_per_m"]
    assert abs(k["updated"] - TRUE_K) < max(3 * k["std"], 0.01 * TRUE_K), k


def test_volts_with_their_calibration_diagnose_like_newtons(recordings, table):
    doc = diagnose(recordings("volts", seed=21, volts="calibrated"), table).json
    _clean_verdict(doc)


def test_volts_without_calibration_are_refused_naming_the_column(recordings, table):
    with pytest.raises(InputError, match=r"column 'u1'.*calibration"):
        diagnose(recordings("volts_raw", seed=21, volts="raw"), table)


def test_one_multisine_on_the_same_lines_of_every_actuator_is_refused(recordings, table):
    with pytest.raises(InputError, match="not independent"):
        diagnose(recordings("multisine", seed=23, multisine=True), table)


@pytest.mark.slow
def test_payload_resonance_is_named_and_nothing_else(recordings, table):
    doc = diagnose(recordings("resonance", seed=24, res=(45.0, 0.03, 0.5)), table).json
    names = [f["effect"] for f in doc["findings"]]
    assert names == ["payload_resonance"], names
    f = doc["findings"][0]["parameters"]["frequency_hz"]["value"]
    assert f == pytest.approx(45.0, rel=0.01)
    assert doc["measurement"]["adc"] == "integrating"


@pytest.mark.slow
def test_a_sigma_delta_chain_is_the_measurement_not_physics(recordings, table):
    # 3.5 samples of converter latency behind a 4th-order 700 Hz Butterworth: what a
    # sigma-delta DAQ does to the readings.
    doc = diagnose(recordings("sigma_delta", seed=25, delay_fine=28, aa=(700.0, 4)), table).json
    names = [f["effect"] for f in doc["findings"]]
    assert set(names) <= {"sampling_offset", "sensor_lowpass"}, names
    m = doc["measurement"]
    assert m["antialias_order"] == 4
    assert m["antialias_hz"] == pytest.approx(700.0, rel=0.05)
    assert m["timing_offset_samples"]["value"] == pytest.approx(3.5, abs=0.15)
    r = doc["residual"]
    assert r["final"] <= 1.5 * r["noise_floor"], r


@pytest.mark.slow
def test_another_sample_rate(recordings, table):
    doc = diagnose(recordings("fs1k", seed=26, fs=1000.0, truth={"ka": 9500.0}), table).json
    _clean_verdict(doc)
    ka = doc["parameters"]["actuator_stiffness_N_per_m"]
    assert abs(ka["updated"] - 9500.0) < max(3 * ka["std"], 0.01 * 9500.0), ka
    assert np.isfinite(doc["residual"]["final"])


def test_a_new_random_phase_multisine_every_period_diagnoses_clean(recordings, table):
    doc = diagnose(recordings("multisine_random", seed=27, multisine="random"), table).json
    _clean_verdict(doc)
