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
from avis.controllers.sampled import closed_loop_matrix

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
    return design_hinf(cfg.table, HinfSpec(), RATE)


def test_without_slycot_the_design_refuses_naming_the_extra(cfg, monkeypatch):
    monkeypatch.setattr(hmod, "slycot_available", lambda: False)
    with pytest.raises(DesignError, match=r"slycot.*avis\[robust\]"):
        design_hinf(cfg.table, HinfSpec(), RATE)


@needs_slycot
def test_hinf_meets_the_isolation_targets_on_the_default_payload(cfg, hinf):
    ev = LoopEvaluator(cfg.table, RATE, float(cfg.section("actuators")["force_limit_N"]), 1e-4, n_freqs=400)
    o = ev.evaluate(hinf.A, hinf.B, hinf.C, hinf.D, robust=False)
    met = o.checks(ev.targets)
    assert o.stable
    assert o.peak_db <= 0.1 and met["peak"]
    assert o.resonance_reduction_db >= 30.0
    assert met["30 Hz"] and met["100 Hz"]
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
    for x in parts:
        got = closed_loop_matrix(perturbed_plant(cfg.table, RATE, (x,)), d.A, d.B, d.C, d.D)
        want = closed_loop_matrix(members[x.name], d.A, d.B, d.C, d.D)
        assert np.max(np.abs(np.linalg.eigvals(got))) == pytest.approx(np.max(np.abs(np.linalg.eigvals(want))),
                                                                      abs=1e-9), x.name
    radii = pair_spectral_radii(cfg.table, RATE, d.A, d.B, d.C, d.D, u)
    assert len(radii) == 66 - 3                     # 12 members, mass/k/ka pairs of one kind left out
    assert "mass x0.3 + mass x3" not in radii
    # The tuned loop shaping is stable on every member alone but not on a light payload with the
    # extra delay (docs/controllers.md's comparison).
    assert radii["mass x0.3 + +1.5 ms delay"] > 1.0
    assert max(radii[k] for k in radii if "mass x0.3" not in k) < 1.0


@needs_slycot
def test_registered_on_request_it_is_a_design_a_mode_and_a_section(cfg):
    from avis.controllers.hinf_entry import register_hinf, unregister_hinf
    from avis.runtime.modes import modes

    assert "hinf" not in registry.names()
    register_hinf()
    try:
        assert "hinf" in registry.names()
        assert modes()["hinf"].design == "hinf"
        assert registry.entry("hinf").section == "hinf"
    finally:
        unregister_hinf()
    assert "hinf" not in registry.names() and "hinf" not in modes()
