"""Benchmarks of the step objects (the hot path). Skipped as timing by --benchmark-disable.

Run with ``pytest tests/bench/test_controllers_bench.py --benchmark-enable``.
"""
from __future__ import annotations

import numpy as np
import pytest

from avis.config import load_payload
from avis.controllers import design_controllers


@pytest.fixture(scope="module")
def designs():
    return design_controllers(load_payload(None), rate_hz=2000.0)


@pytest.mark.parametrize("name", ["loop_shaping", "pole_placement", "lqg"])
def test_bench_step(benchmark, designs, name):
    ctrl = designs.make(name)
    y = np.array([1e-3, -2e-3, 5e-4, 0.0])
    out = benchmark(ctrl.step, y)
    assert out.shape == (4,) and np.all(np.isfinite(out))


def test_bench_step_and_applied(benchmark, designs):
    """What the runtime does per tick: step, then report the applied (limited) force."""
    ctrl = designs.make("lqg")
    y = np.array([1e-3, -2e-3, 5e-4, 0.0])
    applied = np.zeros(4)

    def tick():
        v = ctrl.step(y)
        np.clip(v, -20.0, 20.0, out=applied)
        ctrl.applied(applied)

    benchmark(tick)
    assert np.all(np.isfinite(ctrl.state))
