"""The loop-shaping tuner: its fast realisation, its Pareto front, its determinism, its result."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.config import load_payload
from avis.controllers.loop_shaping import design_loop_shaping
from avis.controllers.objectives import LoopEvaluator, Targets
from avis.controllers.sampled import _freq_response, closed_loop_matrix, discrete_plant
from avis.controllers.spec import specs_from_config
from avis.controllers.tuning import (LEAK_FLOOR_HZ, LoopShapingParameters, _bounds, _FastLoopShaping, pareto_front,
                                     tune_loop_shaping)

RATE = 2000.0
CONFIG = Path(__file__).resolve().parents[2] / "config"


@pytest.mark.parametrize("payload", ["default", "offcentre_optics"])
def test_fast_realisation_is_the_designed_controller(payload):
    """The search's cheap realisation has the runtime design's frequency response and loop poles."""
    cfg = load_payload(CONFIG / f"{payload}.yaml")
    q = LoopShapingParameters(22.0, 0.03, 70.0, 500.0, 700.0, 0.8)
    spec = q.spec(specs_from_config(cfg, RATE).loop_shaping)
    d = design_loop_shaping(cfg.table, spec, RATE)
    zf = np.exp(2j * np.pi * np.logspace(-2, 2.99, 200) / RATE)
    A, B, C, D, Kz = _FastLoopShaping(cfg.table, RATE, spec).build(q, zf)
    K = _freq_response(d.A, d.B, d.C, d.D, zf)
    assert np.max(np.abs(Kz - K)) <= 1e-6 * np.max(np.abs(K))
    assert np.max(np.abs(_freq_response(A, B, C, D, zf) - K)) <= 1e-6 * np.max(np.abs(K))
    plant = discrete_plant(cfg.table, RATE)
    ev = np.sort(np.abs(np.linalg.eigvals(closed_loop_matrix(plant, A, B, C, D))))
    ed = np.sort(np.abs(np.linalg.eigvals(closed_loop_matrix(plant, d.A, d.B, d.C, d.D))))
    assert np.allclose(ev, ed, atol=1e-9)


@dataclasses.dataclass(frozen=True)
class _O:
    peak_db: float
    excess_30hz_db: float
    excess_100hz_db: float


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.integers(-5, 5), st.integers(-5, 5), st.integers(-5, 5)), min_size=1, max_size=30))
def test_pareto_front_is_exactly_the_non_dominated_set(rows):
    pts = [(i, _O(*map(float, r))) for i, r in enumerate(rows)]
    front = pareto_front(pts)
    F = np.array(rows, dtype=float)

    def dominated(x):
        return bool(np.any(np.all(F <= x, axis=1) & np.any(F < x, axis=1)))

    kept = {i for i, _ in front}
    for i, r in enumerate(rows):
        assert (i in kept) == (not dominated(np.array(r, dtype=float)))
    assert [o.peak_db for _, o in front] == sorted(o.peak_db for _, o in front)


def test_short_search_is_deterministic_and_inside_its_box():
    p = load_payload(None).table
    kw = dict(maxiter=3, popsize=5, weights=(0.3,), seed=4)
    a = tune_loop_shaping(p, RATE, 20.0, 1e-4, **kw)
    b = tune_loop_shaping(p, RATE, 20.0, 1e-4, **kw)
    assert a.parameters == b.parameters and a.evaluations == b.evaluations > 0
    q = a.parameters
    lo, hi = zip(*_bounds(RATE))
    assert 10 ** lo[0] * 0.999 <= q.crossover_hz <= 10 ** hi[0] * 1.001
    assert q.leak_hz >= LEAK_FLOOR_HZ * 0.999 and q.lead_pole_hz > q.lead_zero_hz
    # what it reports is what the design it names achieves
    d = design_loop_shaping(p, q.spec(), RATE)
    o = LoopEvaluator(p, RATE, 20.0, 1e-4).evaluate(d.A, d.B, d.C, d.D)
    assert o == a.objectives
    assert a.met == o.checks(Targets())
    for _, po in a.pareto:   # the archive holds only designs that satisfy the hard constraints
        assert po.robust_stable and po.disk_gain_margin_all_db >= 12.0


def test_rounded_parameters_are_what_the_yaml_says():
    q = LoopShapingParameters(26.76867, 0.0206682, 114.0746, 839.229, 855.2254, 1.086253)
    r = q.rounded()
    text = dict(line.split(": ") for line in q.yaml().splitlines())
    assert float(text["bandwidth_hz"]) == r.crossover_hz == 26.77
    assert float(text["rolloff_damping"]) == r.rolloff_damping == 1.09


@pytest.mark.slow
def test_the_tuner_finds_a_design_meeting_every_target_for_the_default_payload():
    """From its own search box (never seeded with a design): issue 16's targets, all of them."""
    cfg = load_payload(None)
    spec = specs_from_config(cfg, RATE)
    r = tune_loop_shaping(cfg.table, RATE, 20.0, spec.sensor_noise_m_per_s2_rms, spec.loop_shaping)
    assert r.all_met, r.met
    assert len(r.pareto) >= 5


def test_lqg_weights_search_reports_what_its_design_achieves():
    """A short LQG search: deterministic, and its figures are the design_lqg design's own."""
    import warnings

    from avis.controllers.state_feedback import design_lqg
    from avis.controllers.tuning_lqg import LQG_BOUNDS, tune_lqg

    p = load_payload(None).table
    a = tune_lqg(p, RATE, 20.0, 1e-4, maxiter=1, popsize=3, seed=2)
    b = tune_lqg(p, RATE, 20.0, 1e-4, maxiter=1, popsize=3, seed=2)
    assert a.parameters == b.parameters and a.evaluations > 0
    x = np.log10([a.parameters.displacement_scale_m, a.parameters.velocity_scale_m_per_s,
                  a.parameters.floor_corner_hz, a.parameters.floor_accel_noise_m_per_s2, a.parameters.force_noise_N])
    assert all(lo - 0.01 <= v <= hi + 0.01 for v, (lo, hi) in zip(x, LQG_BOUNDS))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design_lqg(p, a.parameters.spec(), RATE, 1e-4)
    assert LoopEvaluator(p, RATE, 20.0, 1e-4).evaluate(d.A, d.B, d.C_k, d.D_k) == a.objectives
