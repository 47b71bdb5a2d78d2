"""The designs side by side on one payload: the same objectives, pair robustness, order, tick cost.

What docs/controllers.md's comparison table is generated from (:func:`compare`, then
:func:`markdown_rows`): every design of :func:`avis.controllers.design.design_controllers` (loop
shaping, pole placement, LQG, H-infinity), each judged by
:class:`avis.controllers.objectives.LoopEvaluator` (exact all-loops disk margins where slycot is
installed), by the spectral radius over every pair of perturbations
(avis.controllers.robust_pairs) and by the median cost of one compiled step of its
:class:`avis.controllers.step.StepController` (the same fused state-space kernel for all).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from avis.controllers.design import design_controllers
from avis.controllers.noise_force import sensor_noise_from_config
from avis.controllers.objectives import LoopEvaluator, Objectives, Targets
from avis.controllers.robust_pairs import pair_spectral_radii
from avis.controllers.step import StepController


@dataclass(frozen=True)
class DesignFigures:
    """One design's row: objectives, worst pair, order and step cost.

    Attributes
    ----------
    name : str
    objectives : Objectives
    worst_pair : str
        The pair of perturbations with the largest spectral radius.
    worst_pair_radius : float
        Its spectral radius (< 1: stable on every pair).
    n_states : int
    step_us : float
        Median time of one compiled ``StepController.step`` [us].
    """

    name: str
    objectives: Objectives
    worst_pair: str
    worst_pair_radius: float
    n_states: int
    step_us: float


def step_cost_us(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, rate_hz: float, n: int = 20000) -> float:
    """Median time of one ``StepController.step`` [us] over batches of 1000 calls (deterministic input)."""
    ctrl = StepController("timed", rate_hz, A, B, C, D)
    u = np.random.default_rng(0).standard_normal((1000, 4)) * 1e-3
    batches = []
    for _ in range(max(1, n // 1000)):
        t0 = time.perf_counter_ns()
        for y in u:
            ctrl.step(y)
        batches.append((time.perf_counter_ns() - t0) / 1000 / 1e3)
    return float(np.median(batches))


def compare(cfg: Any, rate_hz: float = 2000.0, timing_calls: int = 20000) -> list[DesignFigures]:
    """Every design of payload ``cfg`` (the H-infinity one among them), on the same objectives.

    Parameters
    ----------
    cfg : PayloadConfig
        The payload.
    rate_hz : float
        Loop rate [Hz].
    timing_calls : int
        Steps timed per design (0: no timing, ``step_us`` is nan).

    Returns
    -------
    list of DesignFigures
        In the registry's order (a design that could not be realized, H-infinity without slycot,
        is left out).
    """
    designs = design_controllers(cfg, rate_hz=rate_hz)
    force_limit = float(cfg.section("actuators")["force_limit_N"])
    noise = next((d.analysis.sensor_noise_m_per_s2_rms for d in designs.designs.values() if d.analysis is not None),
                 1e-4)
    ev = LoopEvaluator(cfg.table, rate_hz, force_limit, noise,
                       sensor_noise=sensor_noise_from_config(cfg.section("sensors")))
    mats = [(n, designs[n].A, designs[n].B, designs[n].C, designs[n].D) for n in designs.names
            if designs[n].analysis is not None]
    out = []
    for name, A, B, C, D in mats:
        o = ev.evaluate(A, B, C, D)
        pairs = pair_spectral_radii(cfg.table, rate_hz, A, B, C, D)
        worst = max(pairs, key=lambda k: pairs[k])
        cost = step_cost_us(A, B, C, D, rate_hz, timing_calls) if timing_calls else float("nan")
        out.append(DesignFigures(name, o, worst, pairs[worst], int(A.shape[0]), cost))
    return out


def markdown_rows(payload: str, rows: list[DesignFigures], targets: Targets | None = None) -> list[str]:
    """docs/controllers.md's table rows for one payload (header by :data:`HEADER`)."""
    t = targets or Targets()
    lines = []
    for r in rows:
        o, met = r.objectives, r.objectives.checks(t)
        missed = [k for k, v in met.items() if not v]
        lines.append(
            f"| {payload} | {r.name} | {o.peak_db:+.3f} | {o.resonance_reduction_db:.1f} | {o.excess_30hz_db:+.2f} | "
            f"{o.excess_100hz_db:+.2f} | +-{o.disk_gain_margin_loop_db:.1f} dB / +-{o.disk_phase_margin_loop_deg:.0f} deg | "
            f"+-{o.disk_gain_margin_all_db:.1f} dB / +-{o.disk_phase_margin_all_deg:.0f} deg | "
            f"{max(o.robust_spectral_radius.values()):.5f} | {r.worst_pair_radius:.5f} ({r.worst_pair}) | "
            f"{r.n_states} | {r.step_us:.2f} | {', '.join(missed) if missed else 'none'} |")
    return lines


#: The table's header (two lines).
HEADER = ("| payload | design | peak [dB] | below passive at resonance [dB] | 30 Hz vs passive [dB] | "
          "100 Hz vs passive [dB] | disk margin per loop | all loops (exact) | worst single member | "
          "worst pair | states | step [us] | targets missed |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|")
