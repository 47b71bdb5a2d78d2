"""Tune the decentralized loop shaping to the limit of the sampled loop, per payload.

The structure of :mod:`avis.controllers.loop_shaping` has six free numbers: crossover f_c (it
sets the skyhook damping c_i), integrator leak f_l, phase lead zero f_z and pole f_p, roll-off
corner f_r and its damping zeta_r. :func:`tune_loop_shaping` searches them with
``scipy.optimize.differential_evolution`` (fixed seed, so the same payload always gives the same
design) against the objectives of :mod:`avis.controllers.objectives` on the sampled loop:

    J = max(peak_dB) + w_hf (excess_30Hz + excess_100Hz) + P

minimising the transmissibility peak (over 0.3-400 Hz as the issue states it, and held under the
same limit from 0.01 Hz up, since a slow leak moves its bump below 0.3 Hz where a band-edge
figure would hide it) and the high-frequency excess over passive
at 30 and 100 Hz, with every constraint a penalty P that is zero only when it holds: the issue's
targets (peak, 30 dB below passive at the resonance, 3 dB better than passive at 30 Hz, not worse
at 100 Hz), balanced disk margins per loop and all loops at once, stability on every member of the
uncertainty set, the sensor-noise force budget and the floor-force budget against the actuator
force limit. It is run for several weights w_hf; every design evaluated that meets all hard
constraints (margins, robust stability, budgets) goes into an archive, and the Pareto front of
that archive over (peak, 30 Hz excess, 100 Hz excess) is reported with the design chosen: the
one of the run at the default weight.

The leak is kept at or above ``LEAK_FLOOR_HZ``: below it the integrator's bias from an
accelerometer offset and drift is not yet modelled (the simulator has no drift), so a lower leak
would be tuned against a sensor that does not exist.
"""
from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass, field
from typing import Callable, Generic, Protocol, TypeVar

import numpy as np
from scipy import optimize, signal

from avis.plant import TableParameters

from avis.controllers.loop_shaping import (channel_zpk, design_loop_shaping, discretize_zpk, mass_line_gain,
                                           sensor_reconstruction)
from avis.controllers.noise_force import SensorNoise
from avis.controllers.objectives import LoopEvaluator, Objectives, Targets, UncertaintySet
from avis.controllers.spec import LoopShapingSpec

#: Lowest integrator leak the tuner may choose [Hz] (module docstring).
LEAK_FLOOR_HZ = 0.02
#: Weights of the high-frequency excess tried (dB of peak per dB of excess); the first is chosen.
HF_WEIGHTS = (0.3, 0.1, 1.0)
#: Penalty per unit of constraint violation (dB, deg / 5, 1e-3 of spectral radius, budget ratio).
PENALTY = 100.0


@dataclass(frozen=True)
class LoopShapingParameters:
    """The six numbers the tuner chooses (all [Hz] but the damping ratio)."""

    crossover_hz: float
    leak_hz: float
    lead_zero_hz: float
    lead_pole_hz: float
    rolloff_hz: float
    rolloff_damping: float

    def spec(self, base: LoopShapingSpec | None = None) -> LoopShapingSpec:
        """These values in a :class:`LoopShapingSpec` (other fields from ``base``)."""
        return dataclasses.replace(base or LoopShapingSpec(), bandwidth_hz=self.crossover_hz, leak_hz=self.leak_hz,
                                   lead_zero_hz=self.lead_zero_hz, lead_pole_hz=self.lead_pole_hz,
                                   rolloff_hz=self.rolloff_hz, rolloff_damping=self.rolloff_damping,
                                   damping_Ns_per_m=None)

    def rounded(self) -> "LoopShapingParameters":
        """Four significant digits (three for the damping): the values a payload file carries."""
        r = lambda v, n=4: float(f"{v:.{n}g}")  # noqa: E731
        return LoopShapingParameters(r(self.crossover_hz), r(self.leak_hz), r(self.lead_zero_hz), r(self.lead_pole_hz),
                                     r(self.rolloff_hz), r(self.rolloff_damping, 3))

    def yaml(self) -> str:
        """The ``controllers.loop_shaping`` keys, rounded as they go into a payload file."""
        return "\n".join([f"bandwidth_hz: {self.crossover_hz:.4g}", f"leak_hz: {self.leak_hz:.4g}",
                          f"lead_zero_hz: {self.lead_zero_hz:.4g}", f"lead_pole_hz: {self.lead_pole_hz:.4g}",
                          f"rolloff_hz: {self.rolloff_hz:.4g}", f"rolloff_damping: {self.rolloff_damping:.3g}"])

    def summary(self) -> dict:
        return dataclasses.asdict(self)


class TunedParameters(Protocol):
    """What a tuner chooses (LoopShapingParameters; LqgParameters of avis.controllers.tuning_lqg)."""

    def summary(self) -> dict:
        """The values, JSON-able."""
        ...


P = TypeVar("P", bound=TunedParameters)


@dataclass(frozen=True)
class TuningResult(Generic[P]):
    """What :func:`tune_loop_shaping` (or the LQG tuner) chose and what it chose from.

    Attributes
    ----------
    parameters : LoopShapingParameters or LqgParameters
    objectives : Objectives
        Of the chosen design as realised by :func:`design_loop_shaping` (fine grid).
    met : dict
        Target -> met, for the chosen design.
    pareto : tuple of (LoopShapingParameters, Objectives)
        Non-dominated archive designs over (peak, 30 Hz excess, 100 Hz excess), best peak first.
    evaluations : int
    seconds : float
        Wall time of the search.
    runs : tuple of dict
        Per weight: the weight, the best J and its parameters.
    """

    parameters: P
    objectives: Objectives
    met: dict
    pareto: tuple = field(repr=False)
    evaluations: int = 0
    seconds: float = 0.0
    runs: tuple = ()

    @property
    def all_met(self) -> bool:
        return all(self.met.values())

    def summary(self, targets: Targets | None = None) -> dict:
        return {"parameters": self.parameters.summary(), "objectives": self.objectives.summary(targets),
                "met": self.met, "evaluations": self.evaluations, "seconds": self.seconds, "runs": list(self.runs),
                "pareto": [{"parameters": q.summary(), "peak_db": o.peak_db, "excess_30hz_db": o.excess_30hz_db,
                            "excess_100hz_db": o.excess_100hz_db,
                            "resonance_reduction_db": o.resonance_reduction_db,
                            "disk_gain_margin_all_db": o.disk_gain_margin_all_db} for q, o in self.pareto]}


def _bounds(rate_hz: float) -> list[tuple[float, float]]:
    """Search box in log10: f_c, f_l, f_z, f_p / f_z, f_r; and zeta_r (linear)."""
    nyq = rate_hz / 2
    return [(np.log10(3.0), np.log10(min(80.0, nyq / 10))), (np.log10(LEAK_FLOOR_HZ), np.log10(0.5)),
            (np.log10(5.0), np.log10(0.3 * nyq)), (np.log10(1.2), np.log10(20.0)),
            (np.log10(0.1 * nyq), np.log10(0.9 * nyq)), (0.3, 1.2)]


def _params(x: np.ndarray) -> LoopShapingParameters:
    fc, fl, fz, ratio, fr = (10.0 ** v for v in x[:5])
    return LoopShapingParameters(float(fc), float(fl), float(fz), float(fz * ratio), float(fr), float(x[5]))


class _FastLoopShaping:
    """The loop-shaping controller of given parameters, realised cheaply for the search.

    The same zpk, Tustin map and second-order sections as :func:`design_loop_shaping`, without
    the python-control objects and the anti-windup gain (which do not change the loop): the
    state space for the loop's poles and noise, the zpk for the frequency response.
    """

    def __init__(self, p: TableParameters, rate_hz: float, base: LoopShapingSpec):
        self.p, self.rate_hz, self.base = p, rate_hz, base
        self.g_inf = mass_line_gain(p)
        self.R = sensor_reconstruction(p, np.ones(4, dtype=bool), base.twist_filter)

    def build(self, q: LoopShapingParameters, zf: np.ndarray):
        spec = q.spec(self.base)
        c = 2 * np.pi * q.crossover_hz / self.g_inf
        blocks, Kd = [], np.zeros((len(zf), 4), complex)
        for i in range(4):
            z, pz, k = discretize_zpk(*channel_zpk(float(c[i]), spec), self.rate_hz, spec.discretization,
                                      q.crossover_hz)
            Kd[:, i] = k * np.prod(zf[:, None] - z[None, :], axis=1) / np.prod(zf[:, None] - pz[None, :], axis=1)
            blocks.append(_sos_chain(signal.zpk2sos(z, pz, k)))
        n = sum(b[0].shape[0] for b in blocks)
        A, B, C, D = np.zeros((n, n)), np.zeros((n, 4)), np.zeros((4, n)), np.zeros((4, 4))
        o = 0
        for i, (a, b, cc, d) in enumerate(blocks):
            m = a.shape[0]
            A[o:o + m, o:o + m], B[o:o + m, i], C[i, o:o + m], D[i, i] = a, b, cc, d
            o += m
        return A, B @ self.R, C, D @ self.R, Kd[:, :, None] * self.R[None, :, :]


def _sos_chain(sos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """One SISO state space of the sections in series (each in controllable form, 2 states)."""
    A = np.zeros((0, 0))
    B, C, D = np.zeros(0), np.zeros(0), 1.0
    for sec in sos:
        a, b, c, d = signal.tf2ss(sec[:3] / sec[3], sec[3:] / sec[3])
        b, c, d = b[:, 0], c[0], float(d[0, 0])
        # series: section input is the chain output so far (C x + D u)
        n0, n1 = A.shape[0], a.shape[0]
        An = np.zeros((n0 + n1, n0 + n1))
        An[:n0, :n0], An[n0:, n0:], An[n0:, :n0] = A, a, np.outer(b, C)
        A = An
        B = np.concatenate([B, b * D])
        C = np.concatenate([d * C, c])
        D = d * D
    return A, B, C, D


#: The tuner aims this far inside each target (dB; the peak 0.02 dB; margins 0.2 dB / 1 deg), so
#: that the design written to a payload file does not sit on a target's edge where a rounding of
#: its parameters could cross it.
SAFETY_DB = 0.1


def _penalty(o: Objectives, t: Targets) -> tuple[float, float]:
    """(hard, soft) constraint violations: hard = margins, robust stability, budgets; soft = targets."""
    t = dataclasses.replace(t, peak_db=t.peak_db - 0.2 * SAFETY_DB,
                            resonance_reduction_db=t.resonance_reduction_db + SAFETY_DB,
                            excess_30hz_db=t.excess_30hz_db - SAFETY_DB, excess_100hz_db=t.excess_100hz_db - SAFETY_DB,
                            disk_gain_margin_db=t.disk_gain_margin_db + 2 * SAFETY_DB,
                            disk_phase_margin_deg=t.disk_phase_margin_deg + 1.0)
    if not o.stable:
        return 1e3, 0.0
    hard = (max(0.0, t.disk_gain_margin_db - o.disk_gain_margin_loop_db)
            + max(0.0, t.disk_phase_margin_deg - o.disk_phase_margin_loop_deg) / 5
            + max(0.0, t.disk_gain_margin_db - o.disk_gain_margin_all_db)
            + max(0.0, t.disk_phase_margin_deg - o.disk_phase_margin_all_deg) / 5
            + sum(max(0.0, r - 0.999999) for r in o.robust_spectral_radius.values()) * 1e3
            + max(0.0, o.noise_force_N_rms / (t.noise_force_fraction * o.force_limit_N) - 1)
            + max(0.0, 3 * o.floor_force_N_rms / o.force_limit_N - 1)
            + max(0.0, o.noise_force_lowfreq_N_rms / (t.lowfreq_noise_force_fraction * o.force_limit_N) - 1))
    # The peak is held below the target everywhere, also below the band (module docstring).
    peak = max(o.peak_db, o.peak_below_band_db)
    soft = (max(0.0, peak - t.peak_db) + max(0.0, t.resonance_reduction_db - o.resonance_reduction_db)
            + max(0.0, o.excess_30hz_db - t.excess_30hz_db) + max(0.0, o.excess_100hz_db - t.excess_100hz_db))
    return hard, soft


def pareto_front(points: list[tuple[P, Objectives]]) -> list[tuple[P, Objectives]]:
    """Non-dominated points over (peak, 30 Hz excess, 100 Hz excess), all minimised; by peak."""
    F = np.array([[o.peak_db, o.excess_30hz_db, o.excess_100hz_db] for _, o in points]).reshape(-1, 3)
    keep = []
    for i in range(len(F)):
        dominated = np.any(np.all(F <= F[i], axis=1) & np.any(F < F[i], axis=1))
        if not dominated:
            keep.append(i)
    return sorted((points[i] for i in keep), key=lambda qo: qo[1].peak_db)


@dataclass(frozen=True)
class Evaluation(Generic[P]):
    """What one candidate of the search gave: its J and what the archive keeps.

    Attributes
    ----------
    J : float
        The objective the search minimises (module docstring).
    parameters : LoopShapingParameters or LqgParameters
    objectives : Objectives or None
        None when no design was realised (outside the structural limits, or the design failed).
    feasible : bool
        Every hard constraint holds (margins, robust stability, budgets): an archive member.
    """

    J: float
    parameters: P
    objectives: Objectives | None = None
    feasible: bool = False

    @property
    def realised(self) -> bool:
        """A design was built and evaluated (what ``TuningResult.evaluations`` counts)."""
        return self.objectives is not None


def search(evaluate: Callable[..., Evaluation[P]], bounds, args: tuple = (), *, seed: int, maxiter: int,
           popsize: int, map_: Callable | None = None) -> tuple[optimize.OptimizeResult, list[tuple[P, Objectives]], int]:
    """One differential-evolution run over ``evaluate``; (result, archive, evaluations).

    Parameters
    ----------
    evaluate : callable
        ``evaluate(x, *args) -> Evaluation`` (a candidates object's bound method, picklable).
        Pure: the same x gives the same Evaluation wherever it runs (a batch worker, this process).
    bounds : sequence of (float, float)
    args : tuple
        Extra arguments of ``evaluate`` (the weight w_hf).
    seed, maxiter, popsize : int
        Of ``scipy.optimize.differential_evolution``.
    map_ : callable, optional
        ``map_(fn, items) -> results in the order of items`` (the built-in ``map``, or
        :class:`avis.tools.batch.DaskMap` for a cluster). None: one candidate at a time in this
        process, the population updated as each candidate improves on its parent (scipy's
        ``updating='immediate'``, how the shipped designs were tuned). Given: each generation
        evaluated at once through it (``updating='deferred'``); every such map, serial or on a
        cluster, gives the same result for the same seed.
    """
    archive: list[tuple[P, Objectives]] = []
    count = [0]

    def keep(e: Evaluation[P]) -> float:
        if e.realised:
            count[0] += 1
        if e.feasible:
            assert e.objectives is not None
            archive.append((e.parameters, e.objectives))
        return e.J

    de = dict(seed=seed, maxiter=maxiter, popsize=popsize, tol=1e-6, polish=False, init="sobol")
    if map_ is None:
        res = optimize.differential_evolution(lambda x, *a: keep(evaluate(x, *a)), bounds, args=args, **de)
    else:
        run = functools.partial(_evaluate_with, evaluate, args)

        def workers(_scalar: Callable, population) -> list[float]:
            # scipy hands its scalar wrapper of the objective; the archive needs each candidate's
            # objectives too, so the whole Evaluation is computed and only J handed back, in order.
            return [keep(e) for e in map_(run, list(population))]

        res = optimize.differential_evolution(lambda x, *a: keep(evaluate(x, *a)), bounds, args=args,
                                              updating="deferred", workers=workers, **de)
    return res, archive, count[0]


def _evaluate_with(evaluate: Callable[..., Evaluation[P]], args: tuple, x: np.ndarray) -> Evaluation[P]:
    """``evaluate(x, *args)``: a module-level function, so a batch worker can unpickle it."""
    return evaluate(x, *args)


class LoopShapingCandidates:
    """The loop-shaping candidates of one payload: J and objectives of a point of the search box.

    Pure and picklable (the evaluator and the fast realisation are plain arrays), so a batch
    worker can evaluate candidates and give exactly what this process would.
    """

    def __init__(self, ev: LoopEvaluator, fast: "_FastLoopShaping", targets: Targets):
        self.ev, self.fast, self.targets = ev, fast, targets

    def evaluate(self, x: np.ndarray, w_hf: float) -> Evaluation[LoopShapingParameters]:
        """The candidate at search coordinates ``x`` (:func:`_bounds`) with weight ``w_hf``."""
        q = _params(x)
        rate_hz = self.fast.rate_hz
        if not (q.lead_pole_hz < 0.45 * rate_hz and q.leak_hz < q.crossover_hz / 4
                and q.rolloff_hz > 2 * q.crossover_hz):
            return Evaluation(1e4, q)
        A, B, C, D, Kz = self.fast.build(q, self.ev.zf)
        o = self.ev.evaluate(A, B, C, D, Kz=Kz)
        hard, soft = _penalty(o, self.targets)
        if not o.stable:
            return Evaluation(1e4, q, o, hard == 0.0)
        peak = max(o.peak_db, o.peak_below_band_db)
        return Evaluation(peak + w_hf * (o.excess_30hz_db + o.excess_100hz_db) + PENALTY * (hard + soft), q, o,
                          hard == 0.0)


def tune_loop_shaping(p: TableParameters, rate_hz: float, force_limit_N: float, sensor_noise_m_per_s2_rms: float,
                      base: LoopShapingSpec | None = None, targets: Targets | None = None,
                      uncertainty: UncertaintySet | None = None, seed: int = 0, maxiter: int = 40,
                      popsize: int = 10, weights: tuple[float, ...] = HF_WEIGHTS,
                      sensor_noise: SensorNoise | None = None,
                      map_: Callable | None = None) -> TuningResult[LoopShapingParameters]:
    """Search the loop-shaping parameters for the plant ``p`` (module docstring).

    Parameters
    ----------
    p : TableParameters
    rate_hz : float
        Loop rate [Hz].
    force_limit_N : float
        Actuator force limit [N].
    sensor_noise_m_per_s2_rms : float
        Accelerometer noise per sample [m/s^2].
    base : LoopShapingSpec, optional
        Fields the tuner does not choose (discretization, twist filter).
    targets, uncertainty : optional
        Defaults: :class:`Targets`, :class:`UncertaintySet`.
    seed, maxiter, popsize : int
        Of ``differential_evolution`` (one run per weight).
    weights : tuple of float
        w_hf per run; the first run's best is the design chosen.
    sensor_noise : SensorNoise, optional
        1/f and random-walk terms of the accelerometers for the low-frequency noise-force budget.
    map_ : callable, optional
        Evaluate each generation at once through this map (:func:`search`; a cluster's map).
    """
    base = base or LoopShapingSpec()
    targets = targets or Targets()
    t0 = time.perf_counter()
    # The search works against the guaranteed all-loops bound (cheap, never above the exact
    # margin); the final evaluation below reports the exact one where slycot is installed.
    ev = LoopEvaluator(p, rate_hz, force_limit_N, sensor_noise_m_per_s2_rms, uncertainty, targets, n_freqs=400,
                       sensor_noise=sensor_noise, exact_disk_margins=False)
    candidates = LoopShapingCandidates(ev, _FastLoopShaping(p, rate_hz, base), targets)
    archive: list[tuple[LoopShapingParameters, Objectives]] = []
    count = 0
    runs, best = [], None
    for k, w in enumerate(weights):
        res, kept, n = search(candidates.evaluate, _bounds(rate_hz), (w,), seed=seed + k, maxiter=maxiter, popsize=popsize,
                              map_=map_)
        archive += kept
        count += n
        q = _params(res.x)
        runs.append({"weight": w, "J": float(res.fun), "parameters": q.summary(), "generations": int(res.nit)})
        if best is None:
            best = q.rounded()
    assert best is not None
    seconds = time.perf_counter() - t0
    # The chosen design, rounded as it is written, as the runtime will realise it, on the fine grid.
    final = LoopEvaluator(p, rate_hz, force_limit_N, sensor_noise_m_per_s2_rms, uncertainty, targets,
                          sensor_noise=sensor_noise)
    d = design_loop_shaping(p, best.spec(base), rate_hz)
    o = final.evaluate(d.A, d.B, d.C, d.D)
    return TuningResult(best, o, o.checks(targets), tuple(pareto_front(archive)), count, seconds, tuple(runs))
