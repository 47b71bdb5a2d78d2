"""The effect registry: a toy effect registered from this test module, and nowhere else, is
simulated, validated, fitted, listed by ``avis simulate --effect`` and reported; a toy point
force runs through the simulator's sub-stepped path.

The toy is a gain error shared by accelerometers 1 and 2 (one amplifier for two channels): the
simulator realises it in the augmented state space (the sensor gains of avis.plant.augmented),
the diagnosis as a factor on two rows of its FRF -- two separate realisations, as for every
registered effect.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np
import pytest

from avis.config import ConfigError, load_payload, parse_payload
from avis.plant.effects import EFFECTS, EffectBase, ParamSpec, SchemaField, effect_from_mapping, register, unregister
from avis.plant.effects.terms import FrfTerms, SimTerms
from avis.plant.effects.validate import positive

CFG = load_payload()
DEFAULT_TEXT = open(CFG.path, encoding="utf-8").read()
TOY = "toy_pair_gain"


@dataclass(frozen=True)
class ToyPairGain(EffectBase):
    """Accelerometers 1 and 2 read ``gain`` times the true acceleration (a shared amplifier)."""

    gain: float
    name: ClassVar[str] = TOY
    main: ClassVar[str] = "gain"
    null: ClassVar[dict[str, float]] = {"gain": 1.0}
    signature: ClassVar[str] = "rows 1 and 2 of the FRF matrix scaled together (toy)"
    standard: ClassVar[dict[str, float]] = {"gain": 1.02}
    schema: ClassVar[dict[str, SchemaField]] = {"gain": SchemaField("float", "reading / true of y1, y2", gt=0)}
    schema_doc: ClassVar[str] = "toy: shared gain of sensors 1 and 2"
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("gain", 1.0, 0.5, 2.0, 0.01),)

    def __post_init__(self) -> None:
        positive(self.gain, f"{TOY}.gain")

    def simulate(self, terms: SimTerms) -> None:
        terms.sensor_gains[:2] *= self.gain

    @classmethod
    def fit_frf(cls, values: Mapping[str, float], channel: int | None, terms: FrfTerms) -> None:
        terms.row[:2] *= values["gain"]


@pytest.fixture
def toy():
    register(ToyPairGain)
    try:
        yield ToyPairGain
    finally:
        unregister(TOY)
    assert TOY not in EFFECTS


def test_builtin_registry_order_and_flags():
    assert list(EFFECTS) == ["com_offset", "plate_flex", "sensor_gain", "actuator_gain", "actuator_lag", "time_delay",
                             "sensor_highpass", "cubic_stiffness", "coulomb_friction", "payload_resonance",
                             "actuator_saturation", "sampling_offset", "channel_skew", "sensor_lowpass"]
    assert {n for n, c in EFFECTS.items() if c.measurement} == {"sampling_offset", "sensor_lowpass"}
    assert {n for n, c in EFFECTS.items() if c.acquisition} == {"sampling_offset", "channel_skew", "sensor_lowpass"}
    assert {n for n, c in EFFECTS.items() if c.substepped} == {"cubic_stiffness", "coulomb_friction"}
    for cls in EFFECTS.values():
        assert cls.fit and cls.signature and cls.main
        assert all(ps.lower <= ps.null <= ps.upper for ps in cls.fit)


def test_register_refuses_a_clash_and_a_non_effect(toy):
    @dataclass(frozen=True)
    class Other(EffectBase):
        gain: float
        name: ClassVar[str] = TOY

    with pytest.raises(ValueError, match="registered already"):
        register(Other)
    with pytest.raises(TypeError):
        register(int)


def test_toy_is_validated(toy):
    assert effect_from_mapping(TOY, {"gain": 1.05}) == ToyPairGain(1.05)
    with pytest.raises(ValueError, match=rf"effect {TOY}: {TOY}.gain must be > 0"):
        effect_from_mapping(TOY, {"gain": -1.0})
    with pytest.raises(ValueError, match="unknown parameter 'gian'"):
        effect_from_mapping(TOY, {"gian": 1.0})
    # The payload file's schema takes its entry from the registry.
    from avis.drivers.sim import SimSettings

    cfg = parse_payload(DEFAULT_TEXT + f"\nsimulation:\n  effects:\n    {TOY}: {{gain: 1.05}}\n", "test.yaml")
    assert SimSettings.from_config(cfg).effects == (ToyPairGain(1.05),)
    with pytest.raises(ConfigError) as err:
        parse_payload(DEFAULT_TEXT + f"\nsimulation:\n  effects:\n    {TOY}: {{gain: -2}}\n", "test.yaml")
    assert err.value.key == f"simulation.effects.{TOY}.gain"


def test_toy_unknown_once_unregistered():
    with pytest.raises(ValueError, match=f"unknown effect '{TOY}'"):
        effect_from_mapping(TOY, {"gain": 1.05})
    with pytest.raises(ConfigError):
        parse_payload(DEFAULT_TEXT + f"\nsimulation:\n  effects:\n    {TOY}: {{gain: 1.05}}\n", "test.yaml")


def test_toy_is_simulated_in_the_time_domain(toy):
    from avis.drivers.sim import SimSettings, SimulatedPlant

    quiet = SimSettings(noise_m_per_s2_rms=0.0, quantize=False)
    u = np.random.default_rng(3).standard_normal((2000, 4))
    y0, _ = SimulatedPlant(CFG, 2000.0, quiet, seed=1).run(u)
    y1, _ = SimulatedPlant(CFG, 2000.0, quiet.with_effects(ToyPairGain(1.05)), seed=1).run(u)
    np.testing.assert_allclose(y1[:, :2], 1.05 * y0[:, :2], rtol=1e-9, atol=1e-12 * np.abs(y0).max())
    np.testing.assert_array_equal(y1[:, 2:], y0[:, 2:])


def test_toy_is_in_the_diagnosis_frf_and_candidates(toy):
    from avis.drivers.sim import SimSettings, SimulatedPlant
    from avis.tools.diagnosis.candidates import all_single_effects
    from avis.tools.diagnosis.effects import EffectInstance, base_values, frf, null_instance

    p = CFG.table
    f = np.linspace(2.0, 400.0, 50)
    H0 = frf(p, base_values(p), [], f, sample_rate_hz=2000.0)
    H1 = frf(p, base_values(p), [EffectInstance(TOY, None, {"gain": 1.05})], f, sample_rate_hz=2000.0)
    np.testing.assert_allclose(H1[..., :2, :], 1.05 * H0[..., :2, :], rtol=1e-12)
    np.testing.assert_array_equal(H1[..., 2:, :], H0[..., 2:, :])
    assert null_instance(TOY).values == {"gain": 1.0}
    assert (TOY, None) in all_single_effects()
    # The diagnosis's model of the toy agrees with the simulator's exact sampled FRF of it
    # (two independent realisations: augmented state space against a row factor).
    Hs = SimulatedPlant(CFG, 2000.0, SimSettings(effects=(ToyPairGain(1.05),))).frf(f)[:, :4]
    np.testing.assert_allclose(Hs, H1[0], rtol=1e-6, atol=1e-9 * np.abs(H1).max())


def test_toy_is_listed_by_avis_simulate(toy, tmp_path, capsys):
    from avis.cli.main import main

    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    assert TOY in capsys.readouterr().out.replace("\n", " ").replace("  ", "")
    out = tmp_path / "toy.csv"
    assert main(["simulate", "--out", str(out), "--duration", "1", "--effect", f"{TOY}:gain=1.05"]) == 0
    import yaml

    truth = yaml.safe_load(out.with_suffix(".yaml").read_text())["truth"]
    assert truth["effects"] == [{"effect": TOY, "channel": None, "parameters": {"gain": 1.05}}]


def test_toy_is_diagnosed_and_reported(toy, tmp_path):
    """A concealed-effect recording of the toy at its standard size: the diagnosis's candidate
    loop names it, recovers its gain, and the report says so in the toy's words."""
    from avis.tools.diagnosis.concealed import generate
    from avis.tools.diagnosis.diagnose import diagnose
    from avis.tools.diagnosis.report_text import verdict

    g = generate(TOY, tmp_path, seed=0)
    doc = diagnose(g.path, CFG.table).json
    physics = [fnd for fnd in doc["findings"] if fnd["effect"] not in ("sampling_offset", "sensor_lowpass")]
    assert physics and physics[0]["effect"] == TOY, json.dumps(doc["findings"], default=str)[:2000]
    assert abs(physics[0]["parameters"]["gain"]["value"] - 1.02) < 0.004
    assert ToyPairGain.signature in physics[0]["evidence"]
    assert f"{TOY} (gain = 1.02" in verdict(doc)


class ToyViscousForce:
    """F = -c v on the four actuator relative velocities: a point force the sub-stepper integrates."""

    signals = "actuator_velocity"

    def __init__(self, c: float):
        self.c = c

    def bind(self, h_min_s, point_mass_kg, stiff_limit):
        pass

    def forces(self, vals, w, dw):
        for v in vals:
            w.append(-self.c * v)
            dw.append(-self.c)

    def path_average(self, s0, s1, w_stiff, out):
        for v0, v1 in zip(s0, s1):
            out.append(-self.c * (v0 + v1) / 2.0)

    def truth(self):
        return {}


@dataclass(frozen=True)
class ToyViscous(EffectBase):
    """Extra viscous damping ``c_Ns_per_m`` in every actuator, as a point force (toy)."""

    c_Ns_per_m: float
    name: ClassVar[str] = "toy_viscous"
    nonlinear: ClassVar[bool] = True
    substepped: ClassVar[bool] = True
    main: ClassVar[str] = "c_Ns_per_m"
    null: ClassVar[dict[str, float]] = {"c_Ns_per_m": 0.0}
    signature: ClassVar[str] = "every resonance more damped (toy)"
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("c_Ns_per_m", 0.0, 0.0, 100.0, 0.1),)

    def point_force(self):
        return ToyViscousForce(self.c_Ns_per_m)

    @classmethod
    def fit_level(cls, values, terms):
        terms.actuator_damping_Ns_per_m = np.full(4, terms.base["Da"] + values["c_Ns_per_m"])


@pytest.fixture
def toy_viscous():
    register(ToyViscous)
    try:
        yield ToyViscous
    finally:
        unregister("toy_viscous")


def test_toy_point_force_is_integrated_by_the_sub_stepper(toy_viscous):
    """A point force registered from here runs through the sub-stepped path; a viscous one is
    linear, so the exact linear plant with that much more actuator damping checks it."""
    from avis.drivers.sim import FloorSettings, SimSettings, SimulatedPlant, TrueParameters
    from avis.tools.diagnosis.effects import EffectInstance, LevelStats, base_values, frf

    c = 5.0
    da = CFG.table.actuator_damping_Ns_per_m
    quiet = SimSettings(noise_m_per_s2_rms=0.0, quantize=False, floor=FloorSettings(kind="none"))
    u = np.random.default_rng(4).standard_normal((4000, 4))
    plant = SimulatedPlant(CFG, 2000.0, quiet.with_effects(ToyViscous(c)), seed=1)
    assert plant.settings.nonlinear
    y_nl, _ = plant.run(u)
    y_lin, _ = SimulatedPlant(CFG, 2000.0, quiet.with_(truth=TrueParameters(actuator_damping_Ns_per_m=da + c)),
                              seed=1).run(u)
    y0, _ = SimulatedPlant(CFG, 2000.0, quiet, seed=1).run(u)
    err = np.abs(y_nl - y_lin).max() / np.abs(y_lin - y0).max()
    assert err < 1e-3, err  # the error on the effect itself (4.4e-5 at 2 sub-steps)
    # The diagnosis's view: the same damping through its level hook.
    p = CFG.table
    f = np.linspace(2.0, 400.0, 40)
    lv = LevelStats(np.ones((1, 4)), np.ones((1, 4)))
    H = frf(p, base_values(p), [EffectInstance("toy_viscous", None, {"c_Ns_per_m": c})], f, lv, sample_rate_hz=2000.0)
    Hl = frf(p.with_(actuator_damping_Ns_per_m=da + c), dict(base_values(p), Da=da + c), [], f,
             sample_rate_hz=2000.0)
    np.testing.assert_allclose(H[0], Hl[0], rtol=1e-9, atol=1e-12 * np.abs(Hl).max())
