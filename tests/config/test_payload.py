"""Payload files: the shipped ones load; every kind of mistake names file, line and key."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from avis.config import ConfigError, default_config_path, list_payloads, load_payload, parse_payload
from avis.plant import modes

DEFAULT_TEXT = default_config_path().read_text()


def test_default_payload_is_the_seed_table_after_updating():
    cfg = load_payload()
    p = cfg.table
    assert cfg.name == "default"
    assert (p.mass_kg, p.inertia_xx_kgm2, p.inertia_yy_kgm2) == (19.274, 0.313, 0.228)
    assert p.spring_stiffness_N_per_m == (6958.0,) * 4
    assert (p.actuator_stiffness_N_per_m, p.actuator_damping_Ns_per_m) == (8902.0, 20.0)
    assert (p.L1_m, p.L2_m, p.a_m) == (0.348, 0.300, 0.055)
    np.testing.assert_allclose([m.undamped_hz for m in modes(p)], [9.13, 10.75, 12.23], atol=0.02)


def test_all_shipped_payloads_load_and_differ():
    cfgs = {c.name: c for c in map(load_payload, list_payloads())}
    assert {"default", "heavy_instrument", "offcentre_optics"} <= set(cfgs)
    heavy, off = cfgs["heavy_instrument"], cfgs["offcentre_optics"]
    assert heavy.table.mass_kg > cfgs["default"].table.mass_kg
    # heavier payload: the working-point law makes the springs stiffer (section 4.2)
    assert min(heavy.table.spring_stiffness_N_per_m) > 6958.0 + 500
    assert (off.table.com_x_m, off.table.com_y_m) != (0.0, 0.0)
    assert np.ptp(off.static.load_N) > 10.0


def _mutate(old: str, new: str) -> str:
    assert old in DEFAULT_TEXT, old
    return DEFAULT_TEXT.replace(old, new, 1)


def _line_of(text: str, needle: str) -> int:
    return next(i for i, ln in enumerate(text.splitlines(), 1) if needle in ln)


CASES = {
    "unknown key": (lambda: _mutate("  a_m: 0.055", "  a_m: 0.055\n  b_m: 0.1"), "geometry.b_m", "b_m: 0.1", "unknown key"),
    "typo in a key": (lambda: _mutate("  mass_kg: 19.274", "  mass_kgg: 19.274"), "mass.mass_kgg", "mass_kgg", "unknown key"),
    "missing key": (lambda: _mutate("  mass_kg: 19.274          # m_sys, section 4.1\n", ""), "mass.mass_kg", "mass:", "missing"),
    "missing section": (lambda: re.sub(r"actuators:\n(  .*\n)+", "", DEFAULT_TEXT), "actuators", "# The seed", "missing"),
    "wrong type": (lambda: _mutate("  mass_kg: 19.274", "  mass_kg: heavy"), "mass.mass_kg", "mass_kg: heavy", "number"),
    "list for a number": (lambda: _mutate("  L1_m: 0.348", "  L1_m: [0.348]"), "geometry.L1_m", "L1_m: [", "single"),
    "negative mass": (lambda: _mutate("  mass_kg: 19.274", "  mass_kg: -19.274"), "mass.mass_kg", "mass_kg: -19", "> 0"),
    "a = 0": (lambda: _mutate("  a_m: 0.055", "  a_m: 0"), "geometry.a_m", "a_m: 0", "> 0"),
    "a beyond half L1": (lambda: _mutate("  a_m: 0.055", "  a_m: 0.2"), "geometry.a_m", "a_m: 0.2", "L1_m / 2"),
    "infinite stiffness": (lambda: _mutate("  stiffness_N_per_m: 6958", "  stiffness_N_per_m: .inf"), "springs.stiffness_N_per_m", "stiffness_N_per_m: .inf", "finite"),
    "bad choice": (lambda: _mutate("  law: constant", "  law: linear"), "springs.law", "law: linear", "one of"),
    "wrong format": (lambda: _mutate("format: avis-payload/1", "format: avis-payload/2"), "format", "format:", "one of"),
    "duplicate key": (lambda: _mutate("  L2_m: 0.300", "  L2_m: 0.300\n  L2_m: 0.301"), "geometry.L2_m", "L2_m: 0.301", "twice"),
    "slope with constant law": (lambda: _mutate("  law: constant", "  law: constant\n  slope_N_per_m: 10"), "springs.slope_N_per_m", "slope_N_per_m", "logarithmic"),
    "log law without reference": (lambda: _mutate("  law: constant", "  law: logarithmic"), "springs.reference_load_N", "springs:", "required"),
    "com outside springs": (lambda: _mutate("  inertia_yy_kgm2: 0.228   # section 4.4", "  inertia_yy_kgm2: 0.228\n  com_x_m: 0.2"), "mass.com_x_m", "com_x_m: 0.2", "outside"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_configuration_names_file_line_and_key(case, tmp_path):
    make, key, line_text, words = CASES[case]
    text = make()
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_payload(path)
    err = info.value
    assert err.file == str(path)
    assert err.key == key
    assert err.line == _line_of(text, line_text), str(err)
    msg = str(err)
    assert msg.startswith(f"{path}:{err.line}:") and f"'{key}'" in msg and words in msg


def test_yaml_syntax_error_names_the_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text(DEFAULT_TEXT.replace("  a_m: 0.055", "  a_m: [0.055"))
    with pytest.raises(ConfigError, match=r"broken.yaml:\d+: is not valid YAML"):
        load_payload(path)


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_payload(tmp_path / "nope.yaml")
    (tmp_path / "empty.yaml").write_text("")
    with pytest.raises(ConfigError, match="empty"):
        load_payload(tmp_path / "empty.yaml")
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match="UTF-8"):
        load_payload(tmp_path / "bin.yaml")


def test_where_points_at_the_key():
    cfg = load_payload()
    assert cfg.where("mass.mass_kg") == f"{cfg.path}:{_line_of(DEFAULT_TEXT, 'mass_kg:')}"
    # keys defaulted by the schema point at their nearest parent in the file (or the file)
    text = re.sub(r"\ncontrollers:\n(  .*\n|\s*\n)*", "\n", DEFAULT_TEXT)
    bare = parse_payload(text, "bare.yaml")
    assert "controllers" not in bare.lines
    assert bare.where("controllers.loop_shaping.bandwidth_hz") == "bare.yaml"
    assert bare.where("geometry.nonexistent") == f"bare.yaml:{_line_of(text, 'geometry:')}"


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, len(DEFAULT_TEXT) - 1), st.text(max_size=6), st.integers(0, 4))
def test_any_edit_is_either_accepted_or_refused_with_a_config_error(pos, insert, cut):
    text = DEFAULT_TEXT[:pos] + insert + DEFAULT_TEXT[pos + cut:]
    try:
        cfg = parse_payload(text, "fuzz.yaml")
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.yaml")
    else:
        assert cfg.table.mass_kg > 0 and cfg.table.a_m > 0


def test_exponent_without_a_dot_is_a_number():
    # PyYAML (YAML 1.1) reads 1e-4 as text; the schema takes it as the number a person means.
    text = DEFAULT_TEXT.replace("noise_m_per_s2_rms: 1.0e-4", "noise_m_per_s2_rms: 1e-4")
    assert "noise_m_per_s2_rms: 1e-4" in text
    cfg = parse_payload(text, "exp.yaml")
    assert cfg.section("sensors")["noise_m_per_s2_rms"] == 1e-4
    with pytest.raises(ConfigError, match="number"):
        parse_payload(text.replace("1e-4", "1e-4x"), "exp.yaml")


def test_a_key_without_its_colon_is_reported_at_its_own_line(tmp_path):
    """PyYAML notices the missing ':' at the next key; the message names the key's line."""
    from avis.config import ConfigError, default_config_path, load_payload

    lines = default_config_path().read_text().splitlines()
    n = next(i for i, ln in enumerate(lines) if ln.strip().startswith("stiffness_N_per_m:"))
    lines[n] = lines[n].replace(":", " ", 1)
    bad = tmp_path / "bad.yaml"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=r"without its ':'") as info:
        load_payload(bad)
    assert info.value.line == n + 1
