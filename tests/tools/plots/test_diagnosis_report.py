"""The diagnosis report with measurement-chain findings sorted among the physics findings.

A ``sampling_offset`` / ``sensor_lowpass`` finding is fitted in layer 0, not in a selection
step, so it has no before/after plot; a physics finding's plot follows the step that added it
(``Diagnosis.finding_steps``), not its place in the sorted list (which raised IndexError when a
chain finding sorted before a physics one).
"""
from __future__ import annotations

import pytest

from avis.config import load_payload
from avis.plant.effects import MEASUREMENT_EFFECTS
from avis.tools.diagnosis.concealed import CHAINS, generate
from avis.tools.diagnosis.diagnose import diagnose
from avis.tools.plots.diagnosis_report import write_report


@pytest.fixture(scope="module")
def diag(tmp_path_factory):
    cfg = load_payload()
    g = generate("coulomb_friction", tmp_path_factory.mktemp("rep"), 2, cfg, chain=CHAINS["aa700"], state_chain=False)
    return diagnose(g.path, cfg.table)


def test_chain_finding_sorted_before_a_physics_finding(diag):
    effects = [f["effect"] for f in diag.json["findings"]]
    assert "sensor_lowpass" in effects and "coulomb_friction" in effects
    # The case the report crashed on: a chain finding ahead of a physics one.
    assert effects.index("sensor_lowpass") < effects.index("coulomb_friction")
    steps = dict(zip(effects, diag.finding_steps))
    assert steps["sensor_lowpass"] is None and steps["coulomb_friction"] == 0
    assert diag.steps[steps["coulomb_friction"]].candidate.effects[-1][0] == "coulomb_friction"


def test_report_plots_each_physics_finding_and_no_chain_finding(diag, tmp_path):
    index = write_report(diag, tmp_path / "report")
    html = index.read_text()
    pngs = sorted(p.name for p in index.parent.glob("finding_*.png"))
    physics = [(k, f["effect"]) for k, f in enumerate(diag.json["findings"]) if f["effect"] not in MEASUREMENT_EFFECTS]
    assert pngs == sorted(f"finding_{k + 1}_{e}.png" for k, e in physics)
    # The page is self-contained: each figure is inline, under its caption.
    assert html.count("data:image/png;base64,") >= len(pngs) + 1
    for k, e in physics:
        assert f"Finding {k + 1}: {e}" in html
    chain = [k for k, f in enumerate(diag.json["findings"]) if f["effect"] in MEASUREMENT_EFFECTS]
    assert all(f"Finding {k + 1}: " not in html for k in chain)
    assert "sensor_lowpass" in html
