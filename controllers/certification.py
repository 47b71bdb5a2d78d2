"""Monte-Carlo certification of designs over the uncertainty set: stable and within a peak, everywhere.

The tuner holds robust stability on each member of :class:`UncertaintySet` varied *alone*
(:meth:`UncertaintySet.members`). A certification asks more of a finished design, on plants the
tuner never saw:

* every **member** of the set (the payload mass and inertias, the spring stiffness k, the
  actuator stiffness ka, an extra transport delay, a first-order actuator lag, one
  accelerometer's gain), as the tuner saw them;
* every **pair** of members that vary different quantities (mass x3 with the 1.5 ms delay,
  sensor 1 and sensor 3 at 0.8, ...): the corners where two worst cases meet;
* ``n`` **random plants** drawn from the box the set spans, every quantity at once: mass factor
  log-uniform over the mass factors' range, k and ka factors uniform over theirs, the delay
  uniform from 0 to the set's, the actuator lag's inverse corner uniform from 0 (no lag) to the
  set's, each sensor's gain uniform between the set's and 1. Plant i is drawn from
  ``numpy.random.default_rng([seed, i])``: the same plant whatever order, process or machine
  evaluates it.

On each plant a design is judged on the sampled loop of :mod:`avis.controllers.objectives`
(ZOH, one sample of computation delay): **stable** when the spectral radius of the closed loop
is below 1 (:func:`avis.controllers.checks.stability_check`'s criterion), and its **peak** is
the largest closed-loop transmissibility 4 z_c / sum(d_i) (section 6.2.2) over the targets' band
(0.3-400 Hz) and below it (the objectives' ``peak_db`` and ``peak_below_band_db``). A case
passes when the loop is stable and, if a peak limit is given, its peak stays within it.

The perturbed transmissibility is the objectives' own formula with the perturbed parts: the
sampled plant with the delay in its shift register and the lag in series
(:func:`avis.controllers.objectives.delayed_zoh_plant`), the floor-to-sensor path scaled by the
sensor gains, the force-to-heave path through the lag, and the hold's response delayed.
"""
from __future__ import annotations

import copy
import dataclasses
import itertools
from dataclasses import dataclass
from typing import Any, Sequence

import control
import numpy as np

from avis.plant import TableParameters, base_response, db, force_response, state_space, transmissibility

from avis.controllers.objectives import LoopEvaluator, UncertaintySet, delayed_zoh_plant
from avis.controllers.sampled import DiscretePlant, _freq_response, closed_loop_matrix, discrete_plant


@dataclass(frozen=True)
class Perturbation:
    """One plant of the certification: the nominal table with these changes (1 / 0 / None: none).

    Attributes
    ----------
    name : str
        What it is (``mass x3``, ``mass x3 + 1.5 ms delay``, ``random 17``).
    mass_factor : float
        Payload mass and both inertias scaled together [-].
    spring_factor, actuator_stiffness_factor : float
        Spring stiffness k and actuator stiffness ka scaled [-].
    extra_delay_s : float
        Transport delay added to the force path [s].
    actuator_lag_hz : float or None
        Corner of a first-order lag in every actuator [Hz]; None: no lag.
    sensor_gains : tuple of 4 float
        Gain of each accelerometer [-].
    """

    name: str
    mass_factor: float = 1.0
    spring_factor: float = 1.0
    actuator_stiffness_factor: float = 1.0
    extra_delay_s: float = 0.0
    actuator_lag_hz: float | None = None
    sensor_gains: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)

    def varies(self) -> frozenset[str]:
        """The quantities this perturbation changes (a sensor's gain counts per sensor)."""
        out = {k for k, v in (("mass", self.mass_factor != 1.0), ("k", self.spring_factor != 1.0),
                              ("ka", self.actuator_stiffness_factor != 1.0), ("delay", self.extra_delay_s > 0),
                              ("lag", self.actuator_lag_hz is not None)) if v}
        return frozenset(out | {f"sensor {i + 1}" for i, g in enumerate(self.sensor_gains) if g != 1.0})

    def combined(self, other: "Perturbation") -> "Perturbation":
        """Both at once (they must vary different quantities)."""
        gains = tuple(a * b for a, b in zip(self.sensor_gains, other.sensor_gains))
        lags = [f for f in (self.actuator_lag_hz, other.actuator_lag_hz) if f is not None]
        return Perturbation(f"{self.name} + {other.name}", self.mass_factor * other.mass_factor,
                            self.spring_factor * other.spring_factor,
                            self.actuator_stiffness_factor * other.actuator_stiffness_factor,
                            self.extra_delay_s + other.extra_delay_s, min(lags) if lags else None,
                            gains)  # type: ignore[arg-type]

    def table(self, p: TableParameters) -> TableParameters:
        """The perturbed table parameters (mass, inertias, k, ka)."""
        f = self.mass_factor
        return p.with_(mass_kg=p.mass_kg * f, inertia_xx_kgm2=p.inertia_xx_kgm2 * f,
                       inertia_yy_kgm2=p.inertia_yy_kgm2 * f,
                       spring_stiffness_N_per_m=tuple(p.springs_N_per_m * self.spring_factor),
                       actuator_stiffness_N_per_m=p.actuator_stiffness_N_per_m * self.actuator_stiffness_factor)

    def summary(self) -> dict:
        return dataclasses.asdict(self)


def members(u: UncertaintySet) -> list[Perturbation]:
    """The set's members as perturbations, in :meth:`UncertaintySet.members`' order and names."""
    out = [Perturbation(f"mass x{f:g}", mass_factor=f) for f in u.mass_factors]
    for f in u.stiffness_factors:
        out += [Perturbation(f"k x{f:g}", spring_factor=f), Perturbation(f"ka x{f:g}", actuator_stiffness_factor=f)]
    if u.extra_delay_s > 0:
        out.append(Perturbation(f"+{u.extra_delay_s * 1e3:g} ms delay", extra_delay_s=u.extra_delay_s))
    if u.actuator_lag_hz > 0:
        out.append(Perturbation(f"{u.actuator_lag_hz:g} Hz actuator lag", actuator_lag_hz=u.actuator_lag_hz))
    if u.sensor_gain != 1.0:
        for i in range(4):
            g = [1.0] * 4
            g[i] = u.sensor_gain
            out.append(Perturbation(f"sensor {i + 1} gain {u.sensor_gain:g}", sensor_gains=tuple(g)))  # type: ignore[arg-type]
    return out


def pairs(singles: Sequence[Perturbation]) -> list[Perturbation]:
    """Every pair of ``singles`` that vary different quantities, each pair once, in order."""
    return [a.combined(b) for a, b in itertools.combinations(singles, 2) if not a.varies() & b.varies()]


def random_plant(u: UncertaintySet, seed: int, i: int) -> Perturbation:
    """Random plant ``i`` of the box the set spans (module docstring), from ``default_rng([seed, i])``."""
    rng = np.random.default_rng([seed, i])
    lo_m, hi_m = min(u.mass_factors, default=1.0), max(u.mass_factors, default=1.0)
    lo_k, hi_k = min(u.stiffness_factors, default=1.0), max(u.stiffness_factors, default=1.0)
    mass = float(np.exp(rng.uniform(np.log(lo_m), np.log(hi_m))))
    k, ka = (float(v) for v in rng.uniform(lo_k, hi_k, 2))
    delay = float(rng.uniform(0.0, u.extra_delay_s))
    inv = float(rng.uniform(0.0, 1.0 / u.actuator_lag_hz)) if u.actuator_lag_hz > 0 else 0.0
    g_lo, g_hi = sorted((u.sensor_gain, 1.0))
    gains = tuple(float(g) for g in rng.uniform(g_lo, g_hi, 4))
    return Perturbation(f"random {i}", mass, k, ka, delay, 1.0 / inv if inv > 0 else None, gains)  # type: ignore[arg-type]


def certification_cases(u: UncertaintySet, n: int, seed: int = 0) -> list[Perturbation]:
    """The members, every pair of them, and ``n`` random plants (module docstring), in that order."""
    singles = members(u)
    return singles + pairs(singles) + [random_plant(u, seed, i) for i in range(n)]


def sampled_plant(p: TableParameters, q: Perturbation, rate_hz: float) -> DiscretePlant:
    """The perturbed force -> sensor sampled plant (ZOH; delay, lag and sensor gains included)."""
    t = q.table(p)
    if q.extra_delay_s > 0 or q.actuator_lag_hz is not None:
        sys = state_space(t).to_control("actuator_accel", ("u",))
        if q.actuator_lag_hz is not None:
            wa = 2 * np.pi * q.actuator_lag_hz
            sys = sys * control.ss(-wa * np.eye(4), wa * np.eye(4), np.eye(4), np.zeros((4, 4)))
        d = delayed_zoh_plant(sys, rate_hz, q.extra_delay_s)
    else:
        d = discrete_plant(t, rate_hz)
    g = np.asarray(q.sensor_gains, dtype=float)[:, None]
    return DiscretePlant(d.Ad, d.Bd, g * d.C, g * d.D, rate_hz)


def perturbed_evaluator(ev: LoopEvaluator, q: Perturbation) -> LoopEvaluator:
    """``ev`` with every plant-dependent part replaced by the perturbed plant's (module docstring).

    The frequency grid, the targets, the noise model and the resonance frequency the reduction is
    read at stay the nominal evaluator's; no uncertainty members (the plant *is* one).
    """
    out = copy.copy(ev)
    t = q.table(ev.p)
    f = ev.freqs_hz
    w = 2 * np.pi * f
    lag = np.ones_like(w, dtype=complex) if q.actuator_lag_hz is None else 1.0 / (1.0 + 1j * w / (2 * np.pi * q.actuator_lag_hz))
    out.p = t
    out.plant = sampled_plant(ev.p, q, ev.rate_hz)
    out.Pw = _freq_response(out.plant.Ad, out.plant.Bd, out.plant.C, out.plant.D, ev.zf)
    out.G_yd = np.asarray(q.sensor_gains)[None, :] * (base_response(t, f, "actuator_accel") @ np.ones(4))
    out.G_zd = transmissibility(t, f)
    out.G_zu = force_response(t, f, "generalized_disp")[:, 0, :] * lag[:, None]
    out.H0 = ev.H0 * np.exp(-1j * w * q.extra_delay_s)
    out.passive_db = db(out.G_zd)
    out.members = []
    return out


@dataclass(frozen=True)
class CaseResult:
    """One design on one plant: stable, its spectral radius, its peak [dB] and where [Hz]."""

    design: str
    case: str
    stable: bool
    spectral_radius: float
    peak_db: float
    peak_hz: float
    passed: bool


class Certifier:
    """Judges every design on one perturbed plant per call: the pure task of a certification.

    Parameters
    ----------
    ev : LoopEvaluator
        The nominal evaluator (payload, rate, force limit, sensor noise, targets, grid).
    controllers : dict
        Design name -> (A, B, C, D) of its discrete controller (accelerations -> forces).
    max_peak_db : float, optional
        A case with a larger peak fails; None: only stability decides.
    """

    def __init__(self, ev: LoopEvaluator, controllers: dict[str, tuple[Any, Any, Any, Any]],
                 max_peak_db: float | None = None):
        self.ev, self.max_peak_db = ev, max_peak_db
        self.controllers = {k: tuple(np.atleast_2d(np.asarray(x, dtype=float)) for x in abcd)
                            for k, abcd in controllers.items()}
        # The controllers' frequency responses do not depend on the plant: once, not per case.
        self.Kz = {k: _freq_response(A, B, C, D, ev.zf) for k, (A, B, C, D) in self.controllers.items()}
        # The peak is held everywhere up to the band's top (the objectives' peak_db and
        # peak_below_band_db together).
        self.shown = ev.freqs_hz <= min(ev.targets.band_hz[1], 0.499 * ev.rate_hz)

    def __call__(self, q: Perturbation) -> tuple[CaseResult, ...]:
        """Every design on the plant ``q``, in the order of ``controllers``."""
        ev = perturbed_evaluator(self.ev, q)
        f = ev.freqs_hz[self.shown]
        out = []
        for name, (A, B, C, D) in self.controllers.items():
            rho = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(ev.plant, A, B, C, D)))))
            tdb = db(ev.responses(self.Kz[name])[0])[self.shown]
            k = int(np.argmax(tdb))
            stable = rho < 1.0
            ok = stable and (self.max_peak_db is None or tdb[k] <= self.max_peak_db)
            out.append(CaseResult(name, q.name, stable, rho, float(tdb[k]), float(f[k]), bool(ok)))
        return tuple(out)


@dataclass(frozen=True)
class DesignCertificate:
    """What a certification found for one design.

    Attributes
    ----------
    design : str
    cases : int
        Plants judged.
    stable_fraction : float
        Of them, the share with a stable loop [-].
    worst_peak_db : float
        The largest peak over the stable cases [dB] (NaN when none is stable).
    worst_peak_case : str
    worst_radius : float
        The largest spectral radius [-], and its case.
    worst_radius_case : str
    failed : tuple of str
        The cases that failed, in case order.
    """

    design: str
    cases: int
    stable_fraction: float
    worst_peak_db: float
    worst_peak_case: str
    worst_radius: float
    worst_radius_case: str
    failed: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.failed

    def summary(self) -> dict:
        out = dataclasses.asdict(self)
        out["failed"] = list(self.failed)
        out["ok"] = self.ok
        return out


def summarize(results: Sequence[Sequence[CaseResult]]) -> list[DesignCertificate]:
    """Per design (first-seen order), from the per-case results of :class:`Certifier` in case order."""
    by: dict[str, list[CaseResult]] = {}
    for row in results:
        for r in row:
            by.setdefault(r.design, []).append(r)
    out = []
    for name, rs in by.items():
        stable = [r for r in rs if r.stable]
        wp = max(stable, key=lambda r: r.peak_db, default=None)
        wr = max(rs, key=lambda r: r.spectral_radius)
        out.append(DesignCertificate(name, len(rs), len(stable) / len(rs), wp.peak_db if wp else float("nan"),
                                     wp.case if wp else "", wr.spectral_radius, wr.case,
                                     tuple(r.case for r in rs if not r.passed)))
    return out


@dataclass(frozen=True)
class Certification:
    """A whole certification: the plants, every design's result on each, the verdict per design.

    Attributes
    ----------
    cases : tuple of Perturbation
        In order: members, pairs, random plants.
    results : tuple of tuple of CaseResult
        Per case (same order), per design.
    designs : tuple of DesignCertificate
    seed : int
        Of the random plants.
    max_peak_db : float or None
        The peak limit a case had to meet (None: stability only).
    """

    cases: tuple[Perturbation, ...]
    results: tuple[tuple[CaseResult, ...], ...]
    designs: tuple[DesignCertificate, ...]
    seed: int = 0
    max_peak_db: float | None = None

    @property
    def ok(self) -> bool:
        return all(d.ok for d in self.designs)

    def summary(self) -> dict:
        return {"seed": self.seed, "max_peak_db": self.max_peak_db, "cases": len(self.cases),
                "random_plants": sum(c.name.startswith("random ") for c in self.cases), "ok": self.ok,
                "designs": [d.summary() for d in self.designs],
                "results": [dataclasses.asdict(r) for row in self.results for r in row]}


def certify(designs: Any, p: TableParameters, force_limit_N: float, n: int, seed: int = 0, max_peak_db: float | None = None,
            uncertainty: UncertaintySet | None = None, map_: Any = map) -> Certification:
    """Certify every realised design of ``designs`` over the uncertainty set (module docstring).

    Parameters
    ----------
    designs : avis.controllers.design.Designs
        From ``design_controllers``; designs that were not realised are left out.
    p : TableParameters
        The nominal table the designs were made for.
    force_limit_N : float
        The actuators' force limit [N] (the evaluator's).
    n : int
        Random plants, on top of the members and their pairs.
    seed : int
        Of the random plants.
    max_peak_db : float, optional
        Peak limit [dB] of a passing case; None: stability only.
    uncertainty : UncertaintySet, optional
    map_ : callable
        ``map_(fn, items) -> results in order``: the built-in map or a batch map
        (:mod:`avis.tools.batch`); one task per plant.
    """
    if n < 0:
        raise ValueError(f"random plants: {n} < 0")
    u = uncertainty or UncertaintySet()
    ctrl = {k: (d.A, d.B, d.C, d.D) for k in designs.names if (d := designs[k]).analysis is not None}
    if not ctrl:
        raise ValueError("no design was realised: nothing to certify")
    noise = next(designs[k].analysis.sensor_noise_m_per_s2_rms for k in ctrl)
    ev = LoopEvaluator(p, designs.rate_hz, force_limit_N, noise, u)
    cases = certification_cases(u, n, seed)
    results = tuple(tuple(r) for r in map_(Certifier(ev, ctrl, max_peak_db), cases))
    return Certification(tuple(cases), results, tuple(summarize(results)), seed, max_peak_db)
