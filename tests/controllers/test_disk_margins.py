"""All-loops disk margins: the D-scaled bound against python-control's exact MIMO disk_margins (slycot)."""
from __future__ import annotations

import control
import numpy as np
import pytest

from avis.config import list_payloads, load_payload
from avis.controllers import design_controllers
from avis.controllers import disk_margins as dmod
from avis.controllers.disk_margins import BOUND_NO_SLYCOT, EXACT, all_loops_disk_margin, mu_upper_bound
from avis.controllers.objectives import LoopEvaluator
from avis.controllers.sampled import _freq_response, _input_loop

RATE = 2000.0

needs_slycot = pytest.mark.skipif(not dmod.slycot_available(), reason="slycot (the robust extra) is not installed")


@pytest.fixture(scope="module")
def shipped():
    """(payload, evaluator, designs) of every payload in config/, designed once."""
    out = []
    for name in list_payloads():
        cfg = load_payload(name)
        out.append((cfg.name, LoopEvaluator(cfg.table, RATE, 20.0, 1e-4, n_freqs=300),
                    design_controllers(cfg, rate_hz=RATE)))
    return out


@needs_slycot
def test_bound_never_exceeds_the_exact_margin_on_any_shipped_design(shipped):
    seen = 0
    for payload, ev, designs in shipped:
        for name in designs.names:
            d = designs[name]
            if d.analysis is None:
                continue
            o = ev.evaluate(d.A, d.B, d.C, d.D, robust=False)
            assert o.disk_margin_all_method == EXACT
            # A guaranteed bound: its margin is at most the exact one (1e-9 dB: AB13MD's rounding
            # where both sit at the optimal scaling).
            assert o.disk_gain_margin_all_bound_db <= o.disk_gain_margin_all_db + 1e-6, (payload, name)
            assert o.disk_phase_margin_all_bound_deg <= o.disk_phase_margin_all_deg + 1e-6, (payload, name)
            # ... and never far below: the Perron scaling is near-optimal on these loops.
            assert o.disk_gain_margin_all_db - o.disk_gain_margin_all_bound_db < 0.5, (payload, name)
            seen += 1
    assert seen >= 3 * len(shipped)


@needs_slycot
def test_pruned_exact_margin_is_disk_margins_over_the_whole_grid(shipped):
    """Computing mu only where the bound exceeds the best exact value loses nothing."""
    _, ev, designs = shipped[0]
    d = designs["pole_placement"]             # the design whose bound is loosest (~0.06 dB)
    f = ev.freqs_hz[::3]
    z = np.exp(2j * np.pi * f / RATE)
    Kz = _freq_response(d.A, d.B, d.C, d.D, z)
    Pw = _freq_response(ev.plant.Ad, ev.plant.Bd, ev.plant.C, ev.plant.D, z)
    M = (Kz / z[:, None, None]) @ Pw
    Z = np.linalg.inv(np.eye(4) - M) - 0.5 * np.eye(4)
    loop = -control.ss(*_input_loop(ev.plant, d.A, d.B, d.C, d.D), 1.0 / RATE)
    r = all_loops_disk_margin(Z, loop, 2 * np.pi * f)
    DM, _, _ = control.disk_margins(loop, 2 * np.pi * f, skew=0.0, returnall=True)
    assert r.alpha_exact == pytest.approx(float(np.min(DM)), rel=1e-8)
    assert r.alpha == r.alpha_exact and r.method == EXACT
    assert r.alpha_bound == pytest.approx(1.0 / np.max(mu_upper_bound(Z)))
    assert r.alpha_bound < r.alpha_exact            # this loop's bound is strictly conservative
    # Without the LTI the same AB13MD figure comes from Z itself.
    assert all_loops_disk_margin(Z).alpha_exact == pytest.approx(r.alpha_exact, rel=1e-8)


def test_without_slycot_the_bound_is_used_and_said(monkeypatch):
    rng = np.random.default_rng(3)
    Z = rng.normal(size=(20, 4, 4)) + 1j * rng.normal(size=(20, 4, 4))
    monkeypatch.setattr(dmod, "slycot_available", lambda: False)
    r = all_loops_disk_margin(Z)
    assert r.method == BOUND_NO_SLYCOT == "bound (slycot absent)"
    assert r.alpha_exact is None
    assert r.alpha == r.alpha_bound == pytest.approx(1.0 / np.max(mu_upper_bound(Z)))
