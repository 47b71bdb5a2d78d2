"""Monte-Carlo certification (controllers/certification.py): its plants, its judgement, exact references.

The perturbed loop is checked against constructions that do not use it: a parameter change
against a fresh evaluator of the changed table, one sample of extra delay against the nominal
loop with the controller's output delayed by one sample, equal sensor gains against a controller
whose input is scaled, each member's spectral radius against the objectives' uncertainty set.
"""
from __future__ import annotations

import numpy as np
import pytest

from avis.config import load_payload
from avis.controllers import design_controllers
from avis.controllers.certification import (CaseResult, Certifier, Perturbation, certification_cases, certify,
                                            members, pairs, random_plant, summarize)
from avis.controllers.objectives import LoopEvaluator, UncertaintySet
from avis.controllers.sampled import closed_loop_matrix
from avis.plant import db

RATE = 2000.0


@pytest.fixture(scope="module")
def setup():
    cfg = load_payload(None)
    designs = design_controllers(cfg, rate_hz=RATE)
    d = designs["loop_shaping"]
    ev = LoopEvaluator(cfg.table, RATE, 20.0, 1e-4)
    return cfg, designs, ev, (d.A, d.B, d.C, d.D)


def _reference(ev: LoopEvaluator, A, B, C, D) -> tuple[float, float]:
    """(spectral radius, peak dB up to the band's top) of a controller on the nominal evaluator."""
    rho = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(ev.plant, A, B, C, D)))))
    from avis.controllers.sampled import _freq_response

    tdb = db(ev.responses(_freq_response(A, B, C, D, ev.zf))[0])
    return rho, float(tdb[ev.freqs_hz <= 400.0].max())


def test_the_nominal_plant_is_the_objectives_own_loop(setup):
    cfg, _, ev, abcd = setup
    (r,) = Certifier(ev, {"ls": abcd})(Perturbation("nominal"))
    o = ev.evaluate(*abcd)
    assert r.stable and r.passed
    assert r.peak_db == max(o.peak_db, o.peak_below_band_db)


def test_a_changed_table_is_a_fresh_evaluator_of_that_table(setup):
    cfg, _, ev, abcd = setup
    q = Perturbation("heavy, soft", mass_factor=2.0, spring_factor=0.9, actuator_stiffness_factor=1.1)
    (r,) = Certifier(ev, {"ls": abcd})(q)
    rho, peak = _reference(LoopEvaluator(q.table(cfg.table), RATE, 20.0, 1e-4), *abcd)
    assert r.spectral_radius == pytest.approx(rho, abs=1e-12)
    assert r.peak_db == pytest.approx(peak, abs=1e-9)


def test_one_sample_of_delay_is_the_controller_output_held_one_sample_longer(setup):
    """tau = T: u(t - T) at the plant is the nominal loop with v[k-1] for v[k] (z^-1 after K)."""
    _, _, ev, (A, B, C, D) = setup
    (r,) = Certifier(ev, {"ls": (A, B, C, D)})(Perturbation("one sample", extra_delay_s=1.0 / RATE))
    n, m = A.shape[0], C.shape[0]
    Ad = np.block([[A, np.zeros((n, m))], [C, np.zeros((m, m))]])
    Bd, Cd, Dd = np.vstack([B, D]), np.hstack([np.zeros((m, n)), np.eye(m)]), np.zeros_like(D)
    rho, peak = _reference(ev, Ad, Bd, Cd, Dd)
    assert r.spectral_radius == pytest.approx(rho, abs=1e-9)
    assert r.peak_db == pytest.approx(peak, abs=1e-6)
    # ... and the delay is seen at all (the peak sits at the leak's bump, where it is not).
    from avis.controllers.certification import perturbed_evaluator
    from avis.controllers.sampled import _freq_response

    Kz = _freq_response(A, B, C, D, ev.zf)
    late = perturbed_evaluator(ev, Perturbation("one sample", extra_delay_s=1.0 / RATE))
    assert np.max(np.abs(db(late.responses(Kz)[0]) - db(ev.responses(Kz)[0]))) > 0.5


def test_equal_sensor_gains_are_a_scaled_controller_input(setup):
    _, _, ev, (A, B, C, D) = setup
    (r,) = Certifier(ev, {"ls": (A, B, C, D)})(Perturbation("low sensors", sensor_gains=(0.8,) * 4))
    rho, peak = _reference(ev, A, 0.8 * B, C, 0.8 * D)
    assert r.spectral_radius == pytest.approx(rho, abs=1e-9)
    assert r.peak_db == pytest.approx(peak, abs=1e-9)


def test_each_member_has_the_spectral_radius_the_tuner_saw(setup):
    _, _, ev, abcd = setup
    radii = ev.evaluate(*abcd).robust_spectral_radius
    singles = members(UncertaintySet())
    assert [q.name for q in singles] == list(radii)
    c = Certifier(ev, {"ls": abcd})
    for q in singles:
        assert c(q)[0].spectral_radius == pytest.approx(radii[q.name], abs=1e-12), q.name


def test_pairs_never_vary_one_quantity_twice_and_random_plants_are_fixed_per_index():
    u = UncertaintySet()
    singles = members(u)
    both = pairs(singles)
    names = {q.name for q in both}
    assert "mass x3 + +1.5 ms delay" in names and "sensor 1 gain 0.8 + sensor 3 gain 0.8" in names
    assert not any("mass x0.3 + mass x3" in n or "k x0.8 + k x1.2" in n for n in names)
    assert len(both) == len(names) == sum(1 for i, a in enumerate(singles) for b in singles[i + 1:]
                                          if not a.varies() & b.varies())
    five, three = certification_cases(u, 5, seed=7), certification_cases(u, 3, seed=7)
    assert five[:-2] == three and five[-1] == random_plant(u, 7, 4) != random_plant(u, 8, 4)
    for q in five[-5:]:
        assert 0.3 <= q.mass_factor <= 3.0 and 0.8 <= q.spring_factor <= 1.2
        assert 0.0 <= q.extra_delay_s <= 1.5e-3 and (q.actuator_lag_hz is None or q.actuator_lag_hz >= 120.0)
        assert all(0.8 <= g <= 1.0 for g in q.sensor_gains)


def test_summary_names_the_worst_cases_and_the_failures():
    rows = [(CaseResult("a", "p1", True, 0.9, 1.0, 10.0, True), CaseResult("b", "p1", True, 0.5, 0.2, 3.0, True)),
            (CaseResult("a", "p2", False, 1.2, 9.0, 11.0, False), CaseResult("b", "p2", True, 0.6, 3.0, 4.0, False))]
    a, b = summarize(rows)
    assert (a.design, a.stable_fraction, a.worst_peak_db, a.worst_peak_case) == ("a", 0.5, 1.0, "p1")
    assert (a.worst_radius, a.worst_radius_case, a.failed, a.ok) == (1.2, "p2", ("p2",), False)
    assert (b.stable_fraction, b.worst_peak_case, b.failed) == (1.0, "p2", ("p2",))


def test_certify_judges_every_design_with_a_peak_limit(setup):
    cfg, designs, _, _ = setup
    small = UncertaintySet(mass_factors=(3.0,), stiffness_factors=(), actuator_lag_hz=0.0, sensor_gain=1.0)
    cert = certify(designs, cfg.table, 20.0, 2, seed=1, max_peak_db=1.0, uncertainty=small)
    assert [c.name for c in cert.cases] == ["mass x3", "+1.5 ms delay", "mass x3 + +1.5 ms delay", "random 0",
                                            "random 1"]
    assert [d.design for d in cert.designs] == list(designs.names)
    pp = next(d for d in cert.designs if d.design == "pole_placement")
    # The untuned pole placement peaks at +2.4 dB on the nominal table: over a 1 dB limit, stable.
    assert pp.stable_fraction == 1.0 and len(pp.failed) == 5 and not cert.ok
    assert pp.worst_peak_db > 2.0
