"""H-infinity design (slycot), pairs of perturbations, and the design's registration on request."""
from __future__ import annotations

import numpy as np
import pytest

from avis.config import load_payload
from avis.controllers import design_controllers, registry
from avis.controllers import hinf as hmod
from avis.controllers.disk_margins import slycot_available
from avis.controllers.hinf import HinfSpec, design_hinf
from avis.controllers.objectives import LoopEvaluator, UncertaintySet
from avis.controllers.registry import DesignError
from avis.controllers.robust_pairs import pair_spectral_radii, perturbations, perturbed_plant

RATE = 2000.0
needs_slycot = pytest.mark.skipif(not slycot_available(), reason="slycot (the robust extra) is not installed")


@pytest.fixture(scope="module")
def cfg():
    return load_payload(None)


@pytest.fixture(scope="module")
def designs(cfg):
    return design_controllers(cfg, rate_hz=RATE)


@pytest.fixture(scope="module")
def hinf(cfg):
    if not slycot_available():
        pytest.skip("slycot (the robust extra) is not installed")
    from avis.controllers.spec import specs_from_config

    return design_hinf(cfg.table, specs_from_config(cfg, RATE).hinf, RATE)


def test_without_slycot_the_design_refuses_naming_the_extra(cfg, monkeypatch):
    monkeypatch.setattr(hmod, "slycot_available", lambda: False)
    with pytest.raises(DesignError, match=r"slycot.*avis\[robust\]"):
        design_hinf(cfg.table, HinfSpec(), RATE)


@needs_slycot
def test_hinf_meets_the_isolation_targets_on_the_default_payload(cfg, hinf):
    ev = LoopEvaluator(cfg.table, RATE, float(cfg.section("actuators")["force_limit_N"]), 1e-4, n_freqs=400)
    o = ev.evaluate(hinf.A, hinf.B, hinf.C, hinf.D)
    met = o.checks(ev.targets)
    assert o.stable and o.robust_stable
    assert o.peak_db <= 0.1 and met["peak"]
    assert o.resonance_reduction_db >= 30.0
    assert met["100 Hz"] and met["disk margin per loop"] and met["disk margin all loops"]
    # Issue 16's 30 Hz target (3 dB better than passive) is missed by a fraction of a dB (the
    # price of the robustness to the light payload with the extra delay; docs/controllers.md).
    assert -3.0 < o.excess_30hz_db < -2.5
    # Reduced by balred from the synthesised order; gamma is above the optimum it was backed off from.
    assert hinf.order == HinfSpec().reduced_order < hinf.full_order
    assert hinf.gamma == pytest.approx(HinfSpec().gamma_backoff * hinf.gamma_opt)


@needs_slycot
def test_hinf_step_is_no_dearer_than_loop_shaping(designs, hinf):
    """The compiled step costs ~(n + 4)^2 multiply-adds: fewer states than loop shaping's is within 2x."""
    n_ls = designs["loop_shaping"].A.shape[0]
    assert (hinf.order + 4) ** 2 <= 2 * (n_ls + 4) ** 2
    ctrl = designs.make("loop_shaping")
    from avis.controllers.step import StepController

    step = StepController("hinf", RATE, hinf.A, hinf.B, hinf.C, hinf.D)
    assert type(step._kern) is type(ctrl._kern)     # the same fused kernel (or the same numpy path)


def test_a_pair_of_one_kind_is_never_formed_and_single_members_match_the_set(cfg, designs):
    u = UncertaintySet()
    parts = perturbations(u)
    members = dict(u.members(cfg.table, RATE))
    assert [x.name for x in parts] == list(members)
    d = designs["loop_shaping"]
    # A pair is both members at once: mass x0.3 with sensor 1 at 0.8 is the light plant read low.
    light = members["mass x0.3"]
    both = perturbed_plant(cfg.table, RATE, (parts[0], parts[-4]))
    np.testing.assert_allclose(both.Ad, light.Ad)
    np.testing.assert_allclose(both.C[0], 0.8 * light.C[0])
    np.testing.assert_allclose(both.C[1:], light.C[1:])
    radii = pair_spectral_radii(cfg.table, RATE, d.A, d.B, d.C, d.D, u)
    assert len(radii) == 66 - 3                     # 12 members, mass/k/ka pairs of one kind left out
    assert "mass x0.3 + mass x3" not in radii
    # The tuned loop shaping is stable on every member alone but not on a light payload with the
    # extra delay (docs/controllers.md's comparison).
    assert radii["mass x0.3 + +1.5 ms delay"] > 1.0
    assert max(radii[k] for k in radii if "mass x0.3" not in k) < 1.0


def test_it_is_a_registered_design_a_mode_and_a_payload_section(cfg):
    from avis.runtime.modes import modes

    assert registry.names()[-1] == "hinf" and registry.entry("hinf").section == "hinf"
    assert modes()["hinf"].design == "hinf" and modes()["hinf+ff"].design == "hinf"
    from avis.controllers.spec import specs_from_config

    assert specs_from_config(cfg, RATE).hinf.design_mass_factor == 0.3     # read from config/default.yaml


@needs_slycot
def test_shipped_payload_passes_every_check_including_pairs_and_disk_margins(designs):
    h = designs["hinf"]
    assert h.ok, h.failures
    names = [c.name for c in h.checks]
    assert any(n.startswith("spectral radius, worst pair") for n in names)
    assert any(n.startswith("disk gain margin all loops [dB] (exact") for n in names)


def test_without_slycot_the_registered_design_fails_alone_and_says_why(cfg, monkeypatch):
    monkeypatch.setattr(hmod, "slycot_available", lambda: False)
    ds = design_controllers(cfg, rate_hz=RATE)
    assert "avis[robust]" in ds["hinf"].error
    assert all(ds[n].ok for n in ds.names if n != "hinf")
    with pytest.raises(DesignError, match="failed its checks"):
        ds.make("hinf")


@pytest.mark.slow
def test_comparison_table_rows_for_every_design():
    """The generator of docs/controllers.md's table: four designs, H-infinity stable on every pair."""
    from avis.controllers.comparison import HEADER, compare, markdown_rows

    cfg = load_payload(None)
    rows = compare(cfg, timing_calls=2000)
    assert [r.name for r in rows] == ["loop_shaping", "pole_placement", "lqg", "hinf"]
    by = {r.name: r for r in rows}
    assert by["hinf"].worst_pair_radius < 1.0 < by["loop_shaping"].worst_pair_radius
    assert by["hinf"].step_us > 0 and by["hinf"].n_states == 12
    lines = markdown_rows(cfg.name, rows)
    assert len(lines) == 4 and all(line.count("|") == HEADER.splitlines()[0].count("|") for line in lines)
