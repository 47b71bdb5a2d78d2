"""Channel skew: one accelerometer read later than the others (a multiplexed converter).

The catalogue's ``channel_skew`` (contract name ``sampling_offset`` with ``channel``), its
sampled FRF, and the diagnosis on recordings of the independent plant (tests/independent_plant.py)
whose converter reads the channels one after another.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from avis.config import load_payload
from avis.plant import SEED_UPDATED
from avis.plant.effects import SKEW_LIMIT_SAMPLES, ChannelSkew, effect_from_mapping, effect_to_dict
from avis.tools.diagnosis.diagnose import diagnose
from avis.tools.diagnosis.effects import base_values, frf, null_instance
from tests.independent_plant import generate

CONFIG = Path(__file__).resolve().parents[3] / "config" / "default.yaml"
FS = 2000.0
F = np.linspace(1.0, 800.0, 400)


def H(effects=(), adc="integrating"):
    return frf(SEED_UPDATED, base_values(SEED_UPDATED), list(effects), F, sample_rate_hz=FS, adc=adc)[0]


# --- catalogue -------------------------------------------------------------------------------


def test_the_contract_shape_builds_a_channel_skew_and_round_trips():
    e = effect_from_mapping("sampling_offset", {"channel": 3, "offset_samples": 0.5})
    assert isinstance(e, ChannelSkew) and e.channel == 3
    assert effect_to_dict(e) == {"effect": "sampling_offset", "channel": 3, "parameters": {"offset_samples": 0.5}}
    # Without a channel it is the chain's common offset, as before.
    assert effect_from_mapping("sampling_offset", {"offset_samples": 0.5}).name == "sampling_offset"


@given(ch=st.integers(1, 4), off=st.floats(-SKEW_LIMIT_SAMPLES, SKEW_LIMIT_SAMPLES, allow_nan=False))
@settings(max_examples=60, deadline=None)
def test_any_valid_skew_round_trips_through_the_contract_shape(ch, off):
    d = effect_to_dict(effect_from_mapping("sampling_offset", {"channel": ch, "offset_samples": off}))
    assert effect_from_mapping(d["effect"], {"channel": d["channel"], **d["parameters"]}) == ChannelSkew(ch, off)


@given(ch=st.one_of(st.integers(-3, 0), st.integers(5, 9)) | st.just(2),
       off=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.just(float("nan"))))
@settings(max_examples=60, deadline=None)
def test_bad_skews_are_refused_naming_the_key(ch, off):
    if 1 <= ch <= 4 and np.isfinite(off) and abs(off) <= SKEW_LIMIT_SAMPLES:
        return
    with pytest.raises(ValueError, match=r"sampling_offset.*(channel|offset_samples)"):
        effect_from_mapping("sampling_offset", {"channel": ch, "offset_samples": off})


# --- model -----------------------------------------------------------------------------------


@pytest.mark.parametrize("adc", ["integrating", "point"])
def test_a_whole_sample_skew_is_exactly_one_row_times_the_shift(adc):
    # A reading k samples late is the sequence shifted by k: row i times exp(-j w k T) exactly.
    H0 = H(adc=adc)
    H2 = H([null_instance("channel_skew", 2, offset_samples=2.0)], adc=adc)
    shift = np.exp(-2j * np.pi * F * 2.0 / FS)
    assert np.allclose(H2[:, 1, :], H0[:, 1, :] * shift[:, None], rtol=1e-9, atol=1e-12 * np.abs(H0).max())
    assert np.array_equal(np.delete(H2, 1, axis=1), np.delete(H0, 1, axis=1))


def test_half_a_sample_of_skew_averages_two_held_forces_on_one_row():
    # Above the rigid-body modes the accelerance is the mass line: the acceleration follows the
    # held force's staircase, so an integrating reading half a sample late is the mean of two
    # consecutive steps, (1 + e^(-j w T)) / 2 -- magnitude cos(w T / 2), not a pure phase
    # exp(-j w T / 2) (1.2 % at 100 Hz, 29 % at 800 Hz), which would misread such a channel.
    H0 = H()
    Hs = H([null_instance("channel_skew", 3, offset_samples=0.5)])
    r = Hs[:, 2, :] / H0[:, 2, :]
    w_T = 2 * np.pi * F / FS
    assert np.allclose(r, ((1 + np.exp(-1j * w_T)) / 2)[:, None], atol=1e-3)
    assert np.all(np.abs(r[F > 400]) < 0.98)
    assert np.array_equal(np.delete(Hs, 2, axis=1), np.delete(H0, 2, axis=1))


def test_skews_of_all_four_channels_are_the_common_offset():
    # Why the diagnosis never skews all four: the model cannot tell it from the chain's offset.
    all4 = [null_instance("channel_skew", c, offset_samples=0.3) for c in range(1, 5)]
    common = [null_instance("sampling_offset", None, offset_samples=0.3)]
    assert np.allclose(H(all4), H(common), rtol=1e-12, atol=1e-14)


# --- diagnosis on the independent plant ------------------------------------------------------


@pytest.fixture(scope="module")
def table():
    return load_payload(CONFIG).table


def _skew_findings(doc):
    return {f["channel"]: f for f in doc["findings"] if f["effect"] == "sampling_offset" and f["channel"]}


def test_one_channel_read_half_a_sample_late_is_found_and_nothing_else(tmp_path, table):
    rec = generate(tmp_path / "skew3.csv", T=45.0, seed=31, skew_fine=(0, 0, 4, 0))  # eighths of a sample
    doc = diagnose(rec, table).json
    found = _skew_findings(doc)
    assert list(found) == [3], [(f["effect"], f["channel"]) for f in doc["findings"]]
    assert [f["effect"] for f in doc["findings"]] == ["sampling_offset"]  # no common offset, no physics
    off = found[3]["parameters"]["offset_samples"]
    assert off["value"] == pytest.approx(0.5, abs=0.05), off
    assert found[3]["indistinguishable_from"] == []
    assert doc["measurement"]["channel_skew_samples"]["3"]["value"] == pytest.approx(0.5, abs=0.05)
    assert doc["unexplained"] == []
    r = doc["residual"]
    assert r["final"] <= 1.5 * r["noise_floor"], r
    assert r["parameters_updated"] > 10 * r["noise_floor"]  # without the skew nothing fits
    assert "channel skew y3 +0.5" in doc["verdict"]


@pytest.mark.slow
def test_a_multiplexer_reading_the_channels_in_turn_is_three_skews_and_the_common_offset(tmp_path, table):
    truth = np.array([0.0, 0.25, 0.5, 0.75])
    rec = generate(tmp_path / "mux.csv", T=45.0, seed=32, skew_fine=(0, 2, 4, 6))
    doc = diagnose(rec, table).json
    found = _skew_findings(doc)
    assert len(found) == 3, [(f["effect"], f["channel"]) for f in doc["findings"]]
    assert {f["effect"] for f in doc["findings"]} == {"sampling_offset"}  # no physics named
    common = doc["measurement"]["timing_offset_samples"]["value"]
    # Each channel's whole timing: the common offset plus its skew (the reference has none).
    absolute = np.array([common + (found[c]["parameters"]["offset_samples"]["value"] if c in found else 0.0)
                         for c in range(1, 5)])
    assert np.allclose(absolute, truth, atol=0.05), absolute
    for c, f in found.items():
        assert f["parameters"]["absolute_offset_samples"]["value"] == pytest.approx(truth[c - 1], abs=0.05)
        # Which channel is the reference is a choice, not a second explanation.
        assert not any(a["effect"] == "sampling_offset" for a in f["indistinguishable_from"])
    assert doc["unexplained"] == []
    r = doc["residual"]
    assert r["final"] <= 1.5 * r["noise_floor"], r


def test_the_simulators_skew_is_found_first_not_explained_by_gains(tmp_path, table):
    # Twenty times less sensor noise than the independent plant: a score test linear at zero
    # skew ranked com_offset and sensor_gain above it, and the greedy selection kept them.
    from avis.drivers.sim.plant import SimulatedPlant
    from avis.drivers.sim.settings import SimSettings
    from avis.recording import standard_columns, write_recording
    from avis.tools.diagnosis.concealed import RATE_HZ, forces

    cfg = load_payload(CONFIG)
    plant = SimulatedPlant(cfg, RATE_HZ, SimSettings(effects=(ChannelSkew(3, 0.5),)), seed=5)
    u = forces(5)
    y, b = plant.run(u)
    path = tmp_path / "sim_skew.csv"
    write_recording(path, standard_columns(("u", "y", "b")),
                    np.column_stack([np.arange(len(u)) / RATE_HZ, u, y, b]), RATE_HZ,
                    {"mode": "open_loop", "excitation": [f"u{i}" for i in range(1, 5)], "payload": cfg.name})
    doc = diagnose(path, cfg.table).json
    assert [(f["effect"], f["channel"]) for f in doc["findings"]] == [("sampling_offset", 3)]
    assert doc["findings"][0]["parameters"]["offset_samples"]["value"] == pytest.approx(0.5, abs=0.01)
    r = doc["residual"]
    assert r["final"] <= 1.5 * r["noise_floor"], r
