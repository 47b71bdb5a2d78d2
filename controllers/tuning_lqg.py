"""Tune the LQG weights (controllers/state_feedback.py) against the same objectives as the loop shaping.

Five numbers (log-scaled search): the Bryson scales of the table's displacement and velocity (the
force scale stays 1 N: only the ratios matter to the LQR), and the Kalman model's floor corner,
floor-acceleration intensity and actuator force noise; the accelerometer noise is the payload's
and is not a free weight. ``scipy.optimize.differential_evolution`` with a fixed seed minimises
the same J as :mod:`avis.controllers.tuning` (peak held everywhere, 30 and 100 Hz excess, the
targets, disk margins per loop and all at once, the uncertainty set and the force budgets as
penalties), every candidate realised by :func:`design_lqg` itself and judged on the sampled loop
with the full 4 x 4 controller (heave, tilts and the coupling of an off-centre mass).
"""
from __future__ import annotations

import dataclasses
import time
import warnings
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import optimize

from avis.plant import TableParameters

from avis.controllers.objectives import LoopEvaluator, Objectives, Targets, UncertaintySet
from avis.controllers.spec import DesignError, LqgSpec
from avis.controllers.state_feedback import design_lqg
from avis.controllers.tuning import PENALTY, Evaluation, TuningResult, _penalty, pareto_front, search

#: Search box, log10 of: displacement scale [m], velocity scale [m/s], floor corner [Hz],
#: floor acceleration [m/s^2 rms per sample], force noise [N rms per sample].
LQG_BOUNDS = ((-4.0, 0.0), (-5.5, -1.0), (np.log10(0.3), np.log10(30.0)), (-6.0, -1.0), (-6.0, -1.0))


@dataclass(frozen=True)
class LqgParameters:
    """The LQG weights the tuner chooses."""

    displacement_scale_m: float
    velocity_scale_m_per_s: float
    floor_corner_hz: float
    floor_accel_noise_m_per_s2: float
    force_noise_N: float

    def spec(self, base: LqgSpec | None = None) -> LqgSpec:
        return dataclasses.replace(base or LqgSpec(), force_scale_N=1.0, adapt_weights=False,
                                   **dataclasses.asdict(self))

    def rounded(self) -> "LqgParameters":
        return LqgParameters(*(float(f"{v:.3g}") for v in dataclasses.astuple(self)))

    def yaml(self) -> str:
        return "\n".join(f"{k}: {v:.3g}" for k, v in dataclasses.asdict(self).items())

    def summary(self) -> dict:
        return dataclasses.asdict(self)


def _params(x: np.ndarray) -> LqgParameters:
    return LqgParameters(*(float(10.0**v) for v in x))


class LqgCandidates:
    """The LQG candidates of one payload: each point of the search box realised by :func:`design_lqg`.

    Pure and picklable, so a batch worker evaluates a candidate exactly as this process would.
    """

    def __init__(self, p: TableParameters, rate_hz: float, sensor_noise_m_per_s2_rms: float, base: LqgSpec | None,
                 ev: LoopEvaluator, targets: Targets, weight: float):
        self.p, self.rate_hz, self.noise, self.base = p, rate_hz, sensor_noise_m_per_s2_rms, base
        self.ev, self.targets, self.weight = ev, targets, weight

    def evaluate(self, x: np.ndarray) -> Evaluation[LqgParameters]:
        """The candidate at search coordinates ``x`` (log10 of :class:`LqgParameters`, :data:`LQG_BOUNDS`)."""
        q = _params(x)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                d = design_lqg(self.p, q.spec(self.base), self.rate_hz, self.noise)
        except (DesignError, ValueError, np.linalg.LinAlgError):
            return Evaluation(1e4, q)
        o = self.ev.evaluate(d.A, d.B, d.C_k, d.D_k)
        if not o.stable:
            return Evaluation(1e4, q, o)
        hard, soft = _penalty(o, self.targets)
        peak = max(o.peak_db, o.peak_below_band_db)
        return Evaluation(peak + self.weight * (o.excess_30hz_db + o.excess_100hz_db) + PENALTY * (hard + soft), q, o,
                          hard == 0.0)


def tune_lqg(p: TableParameters, rate_hz: float, force_limit_N: float, sensor_noise_m_per_s2_rms: float,
             base: LqgSpec | None = None, targets: Targets | None = None, uncertainty: UncertaintySet | None = None,
             seed: int = 0, maxiter: int = 30, popsize: int = 8, weight: float = 0.3,
             map_: Callable | None = None) -> TuningResult[LqgParameters]:
    """Search the LQG weights for the plant ``p`` (module docstring); one run at ``weight``.

    ``map_``: evaluate each generation at once through it (:func:`avis.controllers.tuning.search`).
    """
    targets = targets or Targets()
    t0 = time.perf_counter()
    # The search against the all-loops bound (as tuning.tune_loop_shaping), the final figure exact.
    ev = LoopEvaluator(p, rate_hz, force_limit_N, sensor_noise_m_per_s2_rms, uncertainty, targets, n_freqs=400,
                       exact_disk_margins=False)
    candidates = LqgCandidates(p, rate_hz, sensor_noise_m_per_s2_rms, base, ev, targets, weight)
    res, archive, count = search(candidates.evaluate, LQG_BOUNDS, seed=seed, maxiter=maxiter, popsize=popsize, map_=map_)
    best = _params(res.x).rounded()
    seconds = time.perf_counter() - t0
    final = LoopEvaluator(p, rate_hz, force_limit_N, sensor_noise_m_per_s2_rms, uncertainty, targets)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design_lqg(p, best.spec(base), rate_hz, sensor_noise_m_per_s2_rms)
    o = final.evaluate(d.A, d.B, d.C_k, d.D_k)
    runs = ({"weight": weight, "J": float(res.fun), "parameters": best.summary(), "generations": int(res.nit)},)
    return TuningResult(best, o, o.checks(targets), tuple(pareto_front(archive)), count, seconds, runs)
