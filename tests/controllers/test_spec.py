"""Controller specs from the payload file: bad ones are refused naming the key (and its line)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.config import ConfigError, default_config_path, parse_payload
from avis.controllers import DesignError, design_controllers, specs_from_config
from avis.controllers.spec import ControllerSpecs, LoopShapingSpec, check_specs

BASE = default_config_path().read_text(encoding="utf-8")
HEAD = BASE.split("# controllers:")[0]


def payload_with(block: str) -> str:
    """The default payload with its controllers block replaced by ``block``."""
    return HEAD + block + "\n"


def test_default_file_and_schema_defaults_agree():
    """default.yaml states the schema defaults; an empty block gives the same specs."""
    stated = specs_from_config(parse_payload(BASE, "default.yaml"), 2000.0)
    implied = specs_from_config(parse_payload(HEAD, "bare.yaml"), 2000.0)
    assert stated == implied
    assert stated.loop_shaping == check_specs(ControllerSpecs(), 2000.0).loop_shaping


def test_bandwidth_beyond_nyquist_is_refused_naming_the_key():
    cfg = parse_payload(payload_with("controllers:\n  loop_shaping:\n    bandwidth_hz: 1500\n"), "bad.yaml")
    with pytest.raises(DesignError) as exc:
        design_controllers(cfg, rate_hz=2000.0)
    assert exc.value.key == "controllers.loop_shaping.bandwidth_hz"
    assert "Nyquist" in str(exc.value)
    line = HEAD.count("\n") + 3
    assert f"bad.yaml:{line}" in str(exc.value)


def test_rolloff_beyond_nyquist_depends_on_the_rate():
    cfg = parse_payload(payload_with("controllers:\n  loop_shaping:\n    rolloff_hz: 500\n"), "ro.yaml")
    design_controllers(cfg, rate_hz=2000.0)  # 500 Hz roll-off is fine at 2 kHz
    with pytest.raises(DesignError) as exc:
        design_controllers(cfg, rate_hz=800.0)
    assert exc.value.key == "controllers.loop_shaping.rolloff_hz"


def test_rolloff_not_given_follows_the_rate():
    cfg = parse_payload(BASE, "default.yaml")
    assert specs_from_config(cfg, 2000.0).loop_shaping.rolloff_hz == 500.0
    assert specs_from_config(cfg, 800.0).loop_shaping.rolloff_hz == 200.0
    ds = design_controllers(cfg, rate_hz=800.0)  # designs (whether they pass is the checks' say)
    assert ds["pole_placement"].ok and ds["lqg"].ok


def test_negative_gain_is_refused_naming_the_key():
    with pytest.raises(ConfigError) as exc:
        parse_payload(payload_with("controllers:\n  loop_shaping:\n    damping_Ns_per_m: -50\n"), "neg.yaml")
    assert exc.value.key == "controllers.loop_shaping.damping_Ns_per_m"
    assert "must be > 0" in str(exc.value)
    # Built in code (not from a file) the same spec is refused by check_specs.
    with pytest.raises(DesignError, match="damping_Ns_per_m"):
        check_specs(ControllerSpecs(loop_shaping=LoopShapingSpec(damping_Ns_per_m=-50.0)), 2000.0)


def test_pole_outside_unit_circle_is_refused_naming_the_key():
    block = ("controllers:\n  observer:\n"
             "    observer_poles_z_re: [0.95, 0.95, 0.9, 0.9, 1.02, 0.8]\n"
             "    observer_poles_z_im: [0.05, -0.05, 0.0, 0.0, 0.0, 0.0]\n")
    cfg = parse_payload(payload_with(block), "poles.yaml")
    with pytest.raises(DesignError) as exc:
        design_controllers(cfg, rate_hz=2000.0)
    assert exc.value.key == "controllers.observer.observer_poles_z_re"
    assert "unit circle" in str(exc.value) and "pole 4" in str(exc.value)


def test_explicit_observer_poles_are_placed():
    zo = [0.97, 0.97, 0.96, 0.96, 0.95, 0.94]
    im = [0.02, -0.02, 0.01, -0.01, 0.0, 0.0]
    block = f"controllers:\n  observer:\n    observer_poles_z_re: {zo}\n    observer_poles_z_im: {im}\n"
    ds = design_controllers(parse_payload(payload_with(block), "poles.yaml"), rate_hz=2000.0)
    d = ds["pole_placement"].details
    got = np.sort_complex(np.linalg.eigvals(d.Ad - d.L @ d.C))
    np.testing.assert_allclose(got, np.sort_complex(np.array(zo) + 1j * np.array(im)), atol=1e-10)


def test_unpaired_complex_pole_is_refused():
    block = ("controllers:\n  observer:\n"
             "    observer_poles_z_re: [0.95, 0.95, 0.9, 0.9, 0.9, 0.8]\n"
             "    observer_poles_z_im: [0.05, 0.05, 0.0, 0.0, 0.0, 0.0]\n")
    with pytest.raises(DesignError, match="conjugate") as exc:
        design_controllers(parse_payload(payload_with(block), "p.yaml"), rate_hz=2000.0)
    assert exc.value.key == "controllers.observer.observer_poles_z_im"


def test_half_given_poles_are_refused():
    block = "controllers:\n  observer:\n    observer_poles_z_re: [0.9, 0.9, 0.9, 0.9, 0.9, 0.9]\n"
    with pytest.raises(DesignError) as exc:
        design_controllers(parse_payload(payload_with(block), "p.yaml"), rate_hz=2000.0)
    assert exc.value.key == "controllers.observer.observer_poles_z_im"


def test_unknown_key_is_refused_by_the_schema():
    with pytest.raises(ConfigError) as exc:
        parse_payload(payload_with("controllers:\n  loop_shaping:\n    bandwith_hz: 20\n"), "typo.yaml")
    assert exc.value.key == "controllers.loop_shaping.bandwith_hz"


KEYS = {
    "loop_shaping": ["bandwidth_hz", "damping_Ns_per_m", "leak_hz", "rolloff_hz", "rolloff_damping",
                     "twist_filter", "discretization"],
    "observer": ["observer_bandwidth_hz", "observer_damping", "controller_pole_ratio"],
    "lqg": ["displacement_scale_m", "velocity_scale_m_per_s", "force_scale_N", "floor_corner_hz",
            "floor_accel_noise_m_per_s2", "force_noise_N"],
}
VALUES = st.one_of(st.floats(-1e4, 1e4, allow_nan=False), st.integers(-5000, 5000), st.sampled_from(
    ["text", "null", "[1, 2]", "{a: 1}", ".nan", ".inf", "true"]))


@settings(max_examples=40, deadline=None)
@given(section=st.sampled_from(sorted(KEYS)), data=st.data(), rate=st.sampled_from([500.0, 2000.0, 8000.0]))
def test_any_spec_value_is_designed_or_refused_naming_the_key(section, data, rate):
    """Property: any value for any key either designs or is refused with that key named."""
    key = data.draw(st.sampled_from(KEYS[section]))
    value = data.draw(VALUES)
    text = payload_with(f"controllers:\n  {section}:\n    {key}: {value}\n")
    full = f"controllers.{section}.{key}"
    try:
        cfg = parse_payload(text, "h.yaml")
    except ConfigError as exc:
        assert exc.key == full
        return
    try:
        specs = specs_from_config(cfg, rate)
    except DesignError as exc:
        assert exc.key is not None and exc.key.startswith("controllers.")
        return
    assert isinstance(specs, ControllerSpecs)


def test_pole_multiplicity_beyond_rank_is_refused():
    """Seed 6.3.3: a placed pole may not be repeated more often than rank C = 3."""
    block = ("controllers:\n  observer:\n"
             "    observer_poles_z_re: [0.9, 0.9, 0.9, 0.9, 0.8, 0.7]\n"
             "    observer_poles_z_im: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n")
    with pytest.raises(DesignError, match="multiplicity") as exc:
        design_controllers(parse_payload(payload_with(block), "m.yaml"), rate_hz=2000.0)
    assert exc.value.key == "controllers.observer.observer_poles_z_re"


def test_zoh_discretization_also_meets_the_targets():
    block = "controllers:\n  loop_shaping:\n    discretization: zoh\n"
    ds = design_controllers(parse_payload(payload_with(block), "zoh.yaml"), rate_hz=2000.0)
    assert ds["loop_shaping"].ok, ds["loop_shaping"].failures
    assert ds["loop_shaping"].details.method == "zoh"


@pytest.mark.slow
@settings(max_examples=20, deadline=None)
@given(bw=st.floats(2.0, 200.0), leak_frac=st.floats(0.005, 0.24), ro_frac=st.floats(0.0, 1.0),
       ro_damping=st.floats(0.1, 2.0), obs_hz=st.floats(2.0, 450.0), obs_damping=st.floats(0.05, 1.0),
       ratio=st.floats(1.1, 10.0), vel=st.floats(1e-6, 1.0), force=st.floats(1e-3, 1e3),
       corner=st.floats(0.05, 20.0), floor=st.floats(1e-7, 1.0))
def test_any_valid_spec_designs_or_fails_cleanly(bw, leak_frac, ro_frac, ro_damping, obs_hz, obs_damping, ratio,
                                                 vel, force, corner, floor):
    """Property: whatever consistent numbers, design_controllers returns designs (each ok, or
    with its failures and refused by make) or refuses with a DesignError naming a key; it
    never crashes."""
    ro = 2.05 * bw + ro_frac * (990.0 - 2.05 * bw)
    block = (f"controllers:\n  loop_shaping:\n    bandwidth_hz: {bw:.6e}\n    leak_hz: {bw * leak_frac:.6e}\n"
             f"    rolloff_hz: {ro:.6e}\n    rolloff_damping: {ro_damping:.6e}\n"
             f"  observer:\n    observer_bandwidth_hz: {obs_hz:.6e}\n    observer_damping: {obs_damping:.6e}\n"
             f"    controller_pole_ratio: {ratio:.6e}\n"
             f"  lqg:\n    velocity_scale_m_per_s: {vel:.6e}\n    force_scale_N: {force:.6e}\n"
             f"    floor_corner_hz: {corner:.6e}\n    floor_accel_noise_m_per_s2: {floor:.6e}\n")
    cfg = parse_payload(payload_with(block), "h.yaml")  # %.6e: YAML 1.1 floats need the dot
    try:
        ds = design_controllers(cfg, rate_hz=2000.0)
    except DesignError as exc:
        assert exc.key and exc.key.startswith("controllers.")
        return
    for name in ds.names:
        d = ds[name]
        if d.ok:
            assert d.analysis.stable
            d.make()
        else:
            assert d.failures
            with pytest.raises(DesignError):
                d.make()
