"""Issue 17: the measurement chain is fitted before physics is named.

Recordings from the simulator (time domain, avis.drivers.sim) with a measurement chain the
diagnosis is not told about (or is told about, in the sidecar): a timing offset of -0.5, +0.4,
+2 or +5 samples, point or integrating ADC, a 4th-order 700 Hz anti-aliasing low-pass. On clean
data only the chain is named, with the right values; concealed effects are still named under
a chain; what the sidecar states is checked against the data. The fast suite runs a
representative subset; ``-m slow`` runs every concealed effect under every chain.
"""
from __future__ import annotations

import pytest

from avis.config import load_payload
from avis.plant.effects import MEASUREMENT_EFFECTS
from avis.tools.diagnosis.concealed import CONCEALED, MAIN, generate
from avis.tools.diagnosis.diagnose import diagnose

SEED = 2
CHAINS = {
    "offset-0.5": {"timing_offset_samples": -0.5},
    "offset+0.4": {"timing_offset_samples": 0.4},
    "offset+2": {"timing_offset_samples": 2.0},
    "offset+5": {"timing_offset_samples": 5.0},
    "point": {"adc": "point"},
    "point+2": {"adc": "point", "timing_offset_samples": 2.0},
    "aa700": {"antialias_hz": 700.0, "antialias_order": 4},
    "offset+2+aa700": {"timing_offset_samples": 2.0, "antialias_hz": 700.0, "antialias_order": 4},
}
_CACHE: dict = {}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    cfg = load_payload()
    folder = tmp_path_factory.mktemp("chains")

    def get(case: str, chain: str, stated: bool = False, seed: int = SEED):
        key = (case, chain, stated, seed)
        if key not in _CACHE:
            # Point and integrating sampling of an accelerance differ only in its dynamic part,
            # by less than the acceptance threshold: a point-sampling DAQ states its convention.
            st = stated or (("adc",) if CHAINS[chain].get("adc") == "point" else False)
            g = generate(case, folder, seed, cfg, chain=CHAINS[chain], state_chain=st)
            _CACHE[key] = (g, diagnose(g.path, cfg.table).json)
        return _CACHE[key]

    return get


def _physics(doc):
    return [f for f in doc["findings"] if f["effect"] not in MEASUREMENT_EFFECTS]


def _check_chain(doc, chain):
    m = doc["measurement"]
    want = {"adc": "integrating", "timing_offset_samples": 0.0, "antialias_hz": None} | CHAINS[chain]
    assert m["adc"] == want["adc"], doc["verdict"]
    assert m["timing_offset_samples"]["value"] == pytest.approx(want["timing_offset_samples"], abs=0.02), doc["verdict"]
    if want["antialias_hz"] is None:
        assert m["antialias_hz"] is None, doc["verdict"]
    else:
        assert m["antialias_hz"] == pytest.approx(want["antialias_hz"], rel=0.05), doc["verdict"]
        assert m["antialias_order"] == want["antialias_order"]
    named = {f["effect"] for f in doc["findings"] if f["effect"] in MEASUREMENT_EFFECTS}
    assert ("sampling_offset" in named) == (abs(want["timing_offset_samples"]) > 0), doc["verdict"]
    assert ("sensor_lowpass" in named) == (want["antialias_hz"] is not None), doc["verdict"]


FAST_CLEAN = ["offset-0.5", "offset+5", "point+2", "aa700"]


@pytest.mark.parametrize("chain", FAST_CLEAN)
def test_clean_data_names_only_the_chain_with_the_right_values(run, chain):
    g, doc = run("clean", chain)
    _check_chain(doc, chain)
    assert _physics(doc) == [], doc["verdict"]
    assert doc["unexplained"] == []
    r = doc["residual"]
    assert r["final"] <= 1.5 * r["noise_floor"], doc["verdict"]


@pytest.mark.slow
@pytest.mark.parametrize("chain", [c for c in CHAINS if c not in FAST_CLEAN])
def test_clean_data_names_only_the_chain_slow(run, chain):
    test_clean_data_names_only_the_chain_with_the_right_values(run, chain)


def _check_effect(doc, case):
    phys = _physics(doc)
    assert phys and phys[0]["effect"] == case, doc["verdict"]
    want = CONCEALED[case]
    assert phys[0]["channel"] == want.get("channel")
    key = MAIN[case]
    assert phys[0]["parameters"][key]["value"] == pytest.approx(want[key], rel=0.2), doc["verdict"]
    r = doc["residual"]
    assert r["final"] <= 1.5 * r["noise_floor"], doc["verdict"]


def test_offset_and_filter_together_are_told_apart_with_band_limited_force(tmp_path):
    """A sigma-delta DAQ: +2 samples latency and a 4th-order 700 Hz anti-aliasing filter, the
    force band-limited to 1-400 Hz and 20 x the sensor noise. The filter's group delay (1.19
    samples) and the offset are one linear phase at low frequency; only the roll-off and the
    non-linear phase near 700 Hz, where there is little force, tell them apart. A search over
    order and corner from the offset-only fit took an order-3 filter at +2.29 samples with Da
    +18 % (1.9 x the noise floor)."""
    cfg = load_payload()
    g = generate("clean", tmp_path, SEED, cfg, chain=CHAINS["offset+2+aa700"], state_chain=False,
                 band_hz=(1.0, 400.0), noise_m_per_s2_rms=2e-3)
    doc = diagnose(g.path, cfg.table).json
    _check_chain(doc, "offset+2+aa700")
    assert _physics(doc) == [], doc["verdict"]
    assert doc["parameter_errors"] == [] or all(abs(e["relative_change"]) < 0.06 for e in doc["parameter_errors"])
    r = doc["residual"]
    assert r["final"] <= 1.5 * r["noise_floor"], doc["verdict"]


@pytest.mark.parametrize("case,chain", [("plate_flex", "offset+2+aa700"), ("plate_flex", "offset-0.5"), ("sensor_gain", "offset+0.4"),
                                        ("coulomb_friction", "aa700")])
def test_concealed_effect_still_named_under_an_unstated_chain(run, case, chain):
    g, doc = run(case, chain)
    _check_chain(doc, chain)
    _check_effect(doc, case)


def test_time_delay_is_named_when_the_sidecar_states_the_chain(run):
    """A timing offset and a transport delay are the same u -> y transfer: with the chain stated
    (a DAQ's datasheet) the excess over it is physics."""
    g, doc = run("time_delay", "offset+2", stated=True)
    assert doc["measurement"]["agrees_with_sidecar"] is True
    assert doc["measurement"]["timing_offset_samples"]["value"] == 2.0
    _check_effect(doc, "time_delay")


def test_unstated_positive_offset_lists_time_delay_as_indistinguishable(run):
    g, doc = run("clean", "offset+5")
    off = next(f for f in doc["findings"] if f["effect"] == "sampling_offset")
    assert [a["effect"] for a in off["indistinguishable_from"]] == ["time_delay"]
    assert off["indistinguishable_from"][0]["parameters"]["delay_s"]["value"] == pytest.approx(5 / 2000.0, rel=0.01)


def test_a_wrong_statement_is_reported_and_the_data_win(run, tmp_path):
    """The sidecar claims the simulator's convention (offset 0) for readings taken half a sample
    early: the tool says they disagree and uses what the data show."""
    cfg = load_payload()
    g = generate("clean", tmp_path, SEED, cfg, chain=CHAINS["offset-0.5"], state_chain=False)
    from avis.recording import read_recording, write_recording

    rec = read_recording(g.path)
    meta = {k: v for k, v in rec.meta.items() if k not in ("format", "sample_rate_hz", "columns", "units")}
    meta.update(adc="integrating", timing_offset_samples=0.0)
    write_recording(g.path, rec.columns, rec.data, rec.sample_rate_hz, meta)
    doc = diagnose(g.path, cfg.table).json
    m = doc["measurement"]
    assert m["agrees_with_sidecar"] is False and m["notes"], doc["verdict"]
    assert m["timing_offset_samples"]["value"] == pytest.approx(-0.5, abs=0.02)
    assert "DISAGREES" in doc["verdict"]
    assert _physics(doc) == []


@pytest.mark.slow
@pytest.mark.parametrize("chain", list(CHAINS))
@pytest.mark.parametrize("case", list(CONCEALED))
def test_every_concealed_effect_under_every_chain(run, case, chain):
    stated = case == "time_delay"  # indistinguishable from an unstated offset (see above)
    g, doc = run(case, chain, stated=stated)
    if not stated:
        _check_chain(doc, chain)
    _check_effect(doc, case)
