"""Rig configuration files (avis-rig/1): validated like payload files, errors name file, line and key."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from avis.config import ConfigError, is_rig_file, load_rig, parse_rig
from avis.config.payload import default_config_path
from avis.tools.identification.rigs import ActuatorRig, SingleMountRig, rig_from_config

CONFIG_DIR = Path(__file__).resolve().parents[2] / "config" / "rigs"

GOOD = """format: avis-rig/1
rig: bench
kind: single_mount
single_mount:
  mass_kg: 1.0
  spring_stiffness_N_per_m: 4000
  actuator_damping_Ns_per_m: 3.5
  input_gain_N_per_unit: 2.0e3
  fit: [k, Da, gain]
signals:
  input: u1
  output: x1
"""

ACTUATOR = """format: avis-rig/1
rig: coil
kind: actuator
actuator:
  moving_mass_kg: 0.34275
  stiffness_N_per_m: 10200
  damping_Ns_per_m: 20.7
  force_constant_N_per_A: 14.7
  resistance_ohm: 6.34
"""


def test_shipped_rig_files_load():
    files = sorted(CONFIG_DIR.glob("*.yaml"))
    assert files
    for f in files:
        rig = load_rig(f)
        assert is_rig_file(f) and rig.kind in ("single_mount", "actuator")


def test_good_single_mount_file():
    rig = parse_rig(GOOD, "bench.yaml")
    params = rig_from_config(rig)
    assert isinstance(params, SingleMountRig)
    assert params.input_gain_N_per_unit == 2000.0 and params.actuator_stiffness_N_per_m == 0.0
    assert (rig.input_column, rig.output_column, rig.fit) == ("u1", "x1", ("k", "Da", "gain"))
    assert rig.input == "force" and rig.output == "disp"


def test_actuator_file_defaults():
    rig = parse_rig(ACTUATOR, "coil.yaml")
    assert isinstance(rig_from_config(rig), ActuatorRig) and rig.fit == ("ka", "da", "C2") and rig.output_column == "y1"


def test_payload_file_is_not_a_rig_file(tmp_path):
    assert not is_rig_file(default_config_path())
    assert not is_rig_file(tmp_path / "missing.yaml") and not is_rig_file(None)


@pytest.mark.parametrize("old, new, line, key, match", [
    ("  mass_kg: 1.0", "  mass_kg: -1.0", 5, "single_mount.mass_kg", "must be > 0"),
    ("  mass_kg: 1.0", "  mass_kg: heavy", 5, "single_mount.mass_kg", "must be a number"),
    ("  mass_kg: 1.0", "  mass_kgs: 1.0", 5, "single_mount.mass_kgs", "unknown key"),
    ("  mass_kg: 1.0\n", "", 4, "single_mount.mass_kg", "is missing"),
    ("kind: single_mount", "kind: table", 3, "kind", "must be one of"),
    ("  fit: [k, Da, gain]", "  fit: [k, ka]", 9, "single_mount.fit", "in parallel"),
    ("  fit: [k, Da, gain]", "  fit: [m, k, gain]", 9, "single_mount.fit", "fix m"),
    ("  fit: [k, Da, gain]", "  fit: [k, Q]", 9, "single_mount.fit", "must be one of"),
    ("  fit: [k, Da, gain]", "  fit: [k, k]", 9, "single_mount.fit", "twice"),
    ("format: avis-rig/1", "format: avis-rig/2", 1, "format", "must be one of"),
    ("signals:", "actuator:\n  moving_mass_kg: 1\nsignals:", 10, "actuator", "does not belong"),
    ("  output: x1", "  output: [x1]", 12, "signals.output", "must be a single"),
])
def test_bad_rig_files_name_line_and_key(old, new, line, key, match):
    text = GOOD.replace(old, new)
    assert text != GOOD
    with pytest.raises(ConfigError, match=match) as info:
        parse_rig(text, "bench.yaml")
    err = info.value
    assert (err.line, err.key) == (line, key)
    assert str(err).startswith(f"bench.yaml:{line}: key '{key}':")


def test_kind_without_its_section():
    text = "format: avis-rig/1\nrig: coil\nkind: actuator\n"
    with pytest.raises(ConfigError, match="needs a 'actuator:' section") as info:
        parse_rig(text, "x.yaml")
    assert info.value.line == 3
    with pytest.raises(ConfigError, match="does not belong to a rig of kind actuator") as info:
        parse_rig(GOOD.replace("kind: single_mount", "kind: actuator"), "x.yaml")
    assert (info.value.line, info.value.key) == (4, "single_mount")


def test_yaml_syntax_error_has_a_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(GOOD.replace("  mass_kg: 1.0", "  mass_kg: [1.0"), encoding="utf-8")
    with pytest.raises(ConfigError, match="not valid YAML") as info:
        load_rig(p)
    assert info.value.line is not None


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6),
                    st.sampled_from(["abc", "", "[1, 2]", "{a: 1}", "null", "true", "1e3", ".5", "- x"]))


@settings(max_examples=80, deadline=None)
@given(key=st.sampled_from(["mass_kg", "spring_stiffness_N_per_m", "actuator_damping_Ns_per_m",
                            "input_gain_N_per_unit"]), value=_VALUES)
def test_any_value_loads_or_is_refused_at_its_line(key, value):
    """The parser never crashes and never accepts a non-physical value: a rig loads, or the
    ConfigError names the file, the line of the key and the key."""
    line_no = {"mass_kg": 5, "spring_stiffness_N_per_m": 6, "actuator_damping_Ns_per_m": 7,
               "input_gain_N_per_unit": 8}[key]
    lines = GOOD.splitlines()
    lines[line_no - 1] = f"  {key}: {value}"
    text = "\n".join(lines) + "\n"
    try:
        rig = parse_rig(text, "h.yaml")
    except ConfigError as exc:
        assert exc.line == line_no, str(exc)
        # A YAML syntax error has a line but no key yet; every other refusal names the key.
        assert exc.key == f"single_mount.{key}" or (exc.key is None and "not valid YAML" in str(exc)), str(exc)
        return
    v = rig.section[key]
    assert isinstance(v, float) and np.isfinite(v) and v >= 0 and (v > 0 or key in ("spring_stiffness_N_per_m",
                                                                                     "actuator_damping_Ns_per_m"))


STAGE = """format: avis-rig/1
rig: stage
kind: stage
stage:
  mass_kg: 2.0
  damping_Ns_per_m: 8.0
  input_gain_N_per_unit: 10.0
  fit: [m, D]
  controller:
    kp_unit_per_m: 4000
    kd_unit_s_per_m: 40
"""


def test_stage_file_has_no_spring_and_a_reference():
    from avis.tools.identification.rigs import StageRig

    rig = parse_rig(STAGE, "stage.yaml")
    p = rig_from_config(rig)
    assert isinstance(p, StageRig) and (p.mass_kg, p.damping_Ns_per_m, p.input_gain_N_per_unit) == (2.0, 8.0, 10.0)
    assert (rig.input_column, rig.output_column, rig.reference_column) == ("u1", "x1", "r1")
    assert rig.input == "force" and rig.output == "disp" and rig.fit == ("m", "D")
    # Without a controller the reference is not assumed.
    bare = parse_rig(STAGE.split("  controller:")[0], "stage.yaml")
    assert bare.reference_column is None and bare.section["controller"] == {"kd_unit_s_per_m": 0.0}


@pytest.mark.parametrize("old, new, line, key, match", [
    ("  fit: [m, D]", "  fit: [m, D, gain]", 8, "stage.fit", "fix m"),
    ("  fit: [m, D]", "  fit: [k, D]", 8, "stage.fit", "must be one of"),
    ("  mass_kg: 2.0", "  mass_kg: 0", 5, "stage.mass_kg", "must be > 0"),
    ("    kp_unit_per_m: 4000", "    kp_unit_per_m: -1", 10, "stage.controller.kp_unit_per_m", "must be > 0"),
    ("kind: stage", "kind: single_mount", 4, "stage", "does not belong to a rig of kind single_mount"),
])
def test_bad_stage_files_name_line_and_key(old, new, line, key, match):
    text = STAGE.replace(old, new)
    with pytest.raises(ConfigError, match=match) as info:
        parse_rig(text, "stage.yaml")
    assert (info.value.line, info.value.key) == (line, key)


def test_a_mount_without_a_spring_points_to_the_stage():
    text = GOOD.replace("spring_stiffness_N_per_m: 4000", "spring_stiffness_N_per_m: 0")
    with pytest.raises(ConfigError, match="k \\+ ka must be positive .*kind: stage"):
        parse_rig(text, "bench.yaml")


@settings(max_examples=60, deadline=None)
@given(key=st.sampled_from(["mass_kg", "damping_Ns_per_m", "input_gain_N_per_unit", "controller.kp_unit_per_m",
                            "controller.kd_unit_s_per_m"]), value=_VALUES)
def test_any_stage_value_loads_or_is_refused_at_its_line(key, value):
    """A stage file loads with a physical value, or the error names the line and the key."""
    lines = STAGE.splitlines()
    leaf = key.rpartition(".")[2]
    line_no = next(i for i, ln in enumerate(lines, 1) if ln.strip().startswith(leaf + ":"))
    indent = lines[line_no - 1][: len(lines[line_no - 1]) - len(lines[line_no - 1].lstrip())]
    lines[line_no - 1] = f"{indent}{leaf}: {value}"
    try:
        rig = parse_rig("\n".join(lines) + "\n", "s.yaml")
    except ConfigError as exc:
        assert exc.line == line_no, str(exc)
        assert exc.key == f"stage.{key}" or (exc.key is None and "not valid YAML" in str(exc)), str(exc)
        return
    section = rig.section["controller"] if key.startswith("controller.") else rig.section
    v = section[leaf]
    assert isinstance(v, float) and np.isfinite(v) and v >= 0
    assert v > 0 or leaf in ("damping_Ns_per_m", "kd_unit_s_per_m")
