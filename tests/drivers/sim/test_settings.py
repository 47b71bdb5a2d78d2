"""Simulation settings: the effect and truth parsers (property-based), the YAML section."""
from __future__ import annotations

import pytest
from hypothesis import given, settings, strategies as st

from avis.config import ConfigError, load_payload, parse_payload
from avis.drivers.sim import (
    EFFECTS, ActuatorGain, CoulombFriction, FloorSettings, PlateFlex, SensorFault, SensorGain, SimSettings, TimeDelay,
    TrueParameters, effect_from_mapping, effect_to_dict, parse_effect, parse_truth,
)

DEFAULT_TEXT = open(load_payload().path, encoding="utf-8").read()


def test_parse_effect_examples():
    assert parse_effect("time_delay:delay_s=0.0013") == TimeDelay(0.0013)
    assert parse_effect(" sensor_gain : channel=2, gain=1.05 ") == SensorGain(2, 1.05)
    assert parse_effect("plate_flex:frequency_hz=309,damping_ratio=0.04") == PlateFlex(309.0, 0.04)
    assert parse_effect("coulomb_friction:force_N=0.05") == CoulombFriction(0.05)


@pytest.mark.parametrize("text, message", [
    ("warp_drive:speed=9", "unknown effect"),
    ("time_delay", "delay_s' is missing"),
    ("time_delay:delay=1", "unknown parameter 'delay'"),
    ("time_delay:delay_s=abc", "not a number"),
    ("time_delay:delay_s=-1", ">= 0"),
    ("sensor_gain:channel=5,gain=1", "channel number 1..4"),
    ("sensor_gain:channel=1.5,gain=1", "integer"),
    ("actuator_gain:channel=1,gain=0", "> 0"),
    ("actuator_lag:corner_hz", "key=value"),
    ("time_delay:delay_s=1,delay_s=2", "twice"),
    ("plate_flex:frequency_hz=300,damping_ratio=1.5", "damping_ratio"),
    ("time_delay:delay_s=nan", "finite"),
    ("sensor_gain:channel=inf,gain=1", "integer"),
    ("sensor_gain:channel=nan,gain=1", "integer"),
])
def test_parse_effect_errors_name_the_problem(text, message):
    with pytest.raises(ValueError, match=message):
        parse_effect(text)


def _effect_strategy():
    positive = st.floats(min_value=1e-6, max_value=1e6, allow_nan=False)
    channel = st.integers(1, 4)
    return st.one_of(
        st.builds(TimeDelay, st.floats(0, 1, allow_nan=False)),
        st.builds(SensorGain, channel, positive),
        st.builds(ActuatorGain, channel, positive),
        st.builds(PlateFlex, positive, st.floats(0, 0.99, allow_nan=False)),
        st.builds(CoulombFriction, st.floats(0, 100, allow_nan=False)),
    )


@given(_effect_strategy())
def test_effects_round_trip_through_the_command_line_form(effect):
    d = effect_to_dict(effect)
    parts = [f"{k}={v!r}" for k, v in d["parameters"].items()]
    if d["channel"] is not None:
        parts.append(f"channel={d['channel']}")
    assert parse_effect(f"{effect.name}:{','.join(parts)}") == effect


@settings(max_examples=300)
@given(st.text(max_size=60))
def test_parse_effect_fails_only_with_value_error(text):
    try:
        e = parse_effect(text)
    except ValueError as exc:
        assert str(exc)
    else:
        assert e.name in EFFECTS


@settings(max_examples=300)
@given(st.text(alphabet="kaDmJxy=,.0123456789e-+ _", max_size=40))
def test_parse_truth_fails_only_with_value_error(text):
    try:
        t = parse_truth(text)
    except ValueError as exc:
        assert str(exc)
    else:
        assert all(v > 0 or k.startswith("actuator") for k, v in t.as_dict().items())


def test_parse_truth_aliases_and_errors():
    t = parse_truth("k=7282,ka=10200,Da=20.7,Jxx=0.3")
    assert t == TrueParameters(spring_stiffness_N_per_m=7282.0, actuator_stiffness_N_per_m=10200.0,
                               actuator_damping_Ns_per_m=20.7, inertia_xx_kgm2=0.3)
    assert parse_truth("mass_kg=20").mass_kg == 20.0
    with pytest.raises(ValueError, match="key one of"):
        parse_truth("q=1")
    with pytest.raises(ValueError, match="> 0"):
        parse_truth("k=-5")
    with pytest.raises(ValueError, match="twice"):
        parse_truth("k=1,k=2")


def test_effect_from_mapping_for_every_contract_name():
    names = {"com_offset", "plate_flex", "sensor_gain", "actuator_gain", "actuator_lag", "time_delay",
             "sensor_highpass", "cubic_stiffness", "coulomb_friction"}
    assert names <= set(EFFECTS)
    with pytest.raises(ValueError, match="x_m' is missing"):
        effect_from_mapping("com_offset", {"y_m": 0.0})


def test_floor_and_fault_validation():
    with pytest.raises(ValueError, match="floor kind"):
        FloorSettings(kind="earthquake")
    with pytest.raises(ValueError, match="band_hz"):
        FloorSettings(band_hz=(50.0, 10.0))
    with pytest.raises(ValueError, match="fault kind"):
        SensorFault("smoke")
    with pytest.raises(ValueError, match="substeps"):
        SimSettings(substeps=0)


def _payload_with(simulation_yaml: str):
    return parse_payload(DEFAULT_TEXT + "\nsimulation:\n" + simulation_yaml, "test.yaml")


def test_yaml_simulation_section_builds_settings():
    cfg = _payload_with(
        "  noise_m_per_s2_rms: 2.0e-4\n"
        "  substeps: 4\n"
        "  floor:\n    kind: sine\n    frequency_hz: 12\n    level_m_per_s2_rms: 0.02\n"
        "  truth:\n    spring_stiffness_N_per_m: 7282\n"
        "  effects:\n"
        "    time_delay: {delay_s: 0.0013}\n"
        "    sensor_gain: {channel: 3, gain: 1.05}\n"
        "    plate_flex: {frequency_hz: 309, damping_ratio: 0.04}\n"
        "  fault: {kind: nan, channel: 2, at_s: 1.5}\n")
    s = SimSettings.from_config(cfg)
    assert s.noise_m_per_s2_rms == 2e-4 and s.substeps == 4
    assert s.floor.kind == "sine" and s.floor.frequency_hz == 12.0
    assert s.truth.spring_stiffness_N_per_m == 7282.0
    assert set(s.effects) == {TimeDelay(0.0013), SensorGain(3, 1.05), PlateFlex(309.0, 0.04)}
    assert s.faults == (SensorFault("nan", 2, 1.5),)
    assert SimSettings.from_config(load_payload()) == SimSettings()  # absent section: defaults


@pytest.mark.parametrize("yaml_text, key, snippet_line", [
    ("  effects:\n    time_delay: {delay_s: -1}\n", "simulation.effects.time_delay.delay_s", 2),
    ("  effects:\n    sensor_gain: {gain: 1.1}\n", "simulation.effects.sensor_gain", 2),
    ("  effects:\n    sensor_gain: {gain: 1.1, gains: [1, 1, 1, 1]}\n", "simulation.effects.sensor_gain", 2),
    ("  effects:\n    actuator_gain: {gains: [1, 1, 1]}\n", "simulation.effects.actuator_gain.gains", 2),
    ("  effects:\n    warp: {x: 1}\n", "simulation.effects.warp", 2),
    ("  floor:\n    kind: quake\n", "simulation.floor.kind", 2),
    ("  substeps: 0\n", "simulation.substeps", 1),
])
def test_yaml_errors_name_file_line_and_key(yaml_text, key, snippet_line):
    with pytest.raises(ConfigError) as err:
        SimSettings.from_config(_payload_with(yaml_text))  # the schema, or the settings built from it
    assert err.value.key == key
    assert err.value.file == "test.yaml"
    # The snippet starts two lines after the payload text (blank line, "simulation:").
    assert err.value.line == DEFAULT_TEXT.count("\n") + 2 + snippet_line


def test_physics_errors_from_the_file_name_its_line():
    from avis.drivers.sim import SimulatedPlant
    cfg = _payload_with("  effects:\n    plate_flex: {frequency_hz: 3, damping_ratio: 0.02}\n")
    with pytest.raises(ConfigError) as err:
        SimulatedPlant(cfg, 2000.0)
    assert err.value.key.startswith("simulation.effects.plate_flex")
    assert err.value.line == DEFAULT_TEXT.count("\n") + 2 + 2
    assert "below the twist frequency" in str(err.value)


_KEYS = sorted({f for cls in EFFECTS.values() for f in cls.__dataclass_fields__} | {"bogus"})


@settings(max_examples=400)
@given(st.sampled_from(sorted(EFFECTS)),
       st.lists(st.tuples(st.sampled_from(_KEYS),
                          st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                                    st.integers(-10, 10).map(str), st.text(max_size=5))), max_size=4))
def test_structured_effect_text_fails_only_with_value_error(name, items):
    text = name + ":" + ",".join(f"{k}={v}" for k, v in items)
    try:
        e = parse_effect(text)
    except ValueError as exc:
        assert name in str(exc) or "effect" in str(exc)
    else:
        assert e.name == name


def test_yaml_gains_for_several_channels():
    cfg = _payload_with("  effects:\n    sensor_gain: {gains: [1.0, 1.05, 1.0, 0.97]}\n"
                        "    actuator_gain: {channel: 3, gain: 0.9}\n")
    s = SimSettings.from_config(cfg)
    assert set(s.effects) == {SensorGain(2, 1.05), SensorGain(4, 0.97), ActuatorGain(3, 0.9)}
