"""The payload rewrite (config/rewrite.py): values replaced in place, everything else kept."""
from __future__ import annotations

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.config import ConfigError, default_config_path
from avis.config.rewrite import format_value, rewrite_values


def test_a_value_in_a_flow_mapping_and_on_a_continued_line():
    text = ("# head\nsection:\n  flow: {k: 1.5, m: 2}  # a flow mapping\n  long:\n    3.0\n"
            "  kept: 4 # four\n# next\nother:\n  f: 1\n")
    out = rewrite_values(text, {"section.flow.k": 2.25, "section.long": 9.5}, "note")
    doc = yaml.safe_load(out)
    assert doc == {"section": {"flow": {"k": 2.25, "m": 2}, "long": 9.5, "kept": 4}, "other": {"f": 1}}
    lines = out.splitlines()
    assert lines[0] == "# note" and lines[1] == "# head"
    assert "  flow: {k: 2.25, m: 2} # a flow mapping (k was 1.5; avis identify)" in lines
    assert "  kept: 4 # four" in lines and "# next" in lines  # untouched comments stay where they were
    assert lines.index("# next") == lines.index("  kept: 4 # four") + 1


def test_comments_and_order_of_a_shipped_payload_survive():
    path = default_config_path()
    text = path.read_text(encoding="utf-8")
    out = rewrite_values(text, {"springs.stiffness_N_per_m": 7218.1234, "mass.com_x_m": 0.0123}, "n")
    old, new = text.splitlines(), out.splitlines()[1:]
    changed = [(a, b) for a, b in zip(old, new) if a != b]
    # The spring's line and the line after the mass section (com_x_m inserted) differ; nothing else moved.
    assert any("stiffness_N_per_m: 7218.12" in b and "(was 6958; avis identify)" in b for _, b in changed)
    assert sum(1 for ln in new if "com_x_m: 0.0123" in ln) == 1
    assert len(new) == len(old) + 1
    assert [ln for ln in new if ln.lstrip().startswith("#")] == [ln for ln in old if ln.lstrip().startswith("#")]


def test_a_missing_section_is_named():
    with pytest.raises(ConfigError, match="no section 'nowhere'"):
        rewrite_values("a:\n  b: 1\n", {"nowhere.k": 1.0}, "n", source="p.yaml")
    with pytest.raises(ConfigError, match="p.yaml: cannot read"):
        rewrite_values("a: [\n", {"a.k": 1.0}, "n", source="p.yaml")


@settings(max_examples=200, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False, min_value=-1e12, max_value=1e12))
def test_every_number_reads_back_as_a_number_to_yaml_1_1(v):
    """PyYAML (YAML 1.1) reads ``1e-05`` as a string: the written text must be a number to it."""
    text = format_value(v)
    got = yaml.safe_load(f"x: {text}")["x"]
    assert isinstance(got, (int, float)) and got == pytest.approx(float(f"{v:.6g}"), rel=1e-12, abs=0)


@settings(max_examples=60, deadline=None)
@given(k=st.floats(1e2, 1e6), flow=st.booleans(), comment=st.booleans())
def test_rewrite_then_load_gives_the_value_property(k, flow, comment):
    c = "  # unit N/m" if comment else ""
    body = f"s: {{k: 1, j: 2}}{c}\n" if flow else f"s:\n  k: 1{c}\n  j: 2\n"
    out = rewrite_values(body, {"s.k": k}, "n")
    doc = yaml.safe_load(out)
    assert doc["s"]["k"] == pytest.approx(k, rel=1e-5) and doc["s"]["j"] == 2
    assert ("unit N/m" in out) == comment
