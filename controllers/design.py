"""Design every controller for a payload, check each on the sampled loop, hand out step objects.

``design_controllers(cfg, rate_hz)`` is what the runtime (payload swap) and ``avis design``
call. A design that fails one of its checks stays in the report with the reasons but
:meth:`Designs.make` refuses to build it, so it never reaches the loop.
"""
from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from avis.jsonable import to_jsonable
from avis.plant import TableParameters, db, transmissibility

from avis.controllers.loop_shaping import LoopShapingDesign, design_loop_shaping
from avis.controllers.sampled import LoopAnalysis, analyze_loop, default_freqs_hz, discrete_plant
from avis.controllers.spec import ControllerSpecs, DesignError, specs_from_config
from avis.controllers.state_feedback import ObserverDesign, design_lqg, design_observer
from avis.controllers.step import PassiveController, StepController

NAMES = ("loop_shaping", "pole_placement", "lqg")
#: design name -> its section under ``controllers:`` in the payload file (the pole-placement
#: design is configured by its observer poles, so its section is ``controllers.observer``).
SPEC_SECTION = {"loop_shaping": "loop_shaping", "pole_placement": "observer", "lqg": "lqg"}

#: Acceptance thresholds. Loop shaping: peak <= +3 dB, 30/100 Hz no worse than
#: passive + 1 dB. Observer (pole placement): peak below passive. LQG: peak <= +6 dB. Every
#: design: stable, and every SISO loop (broken at one actuator, the others closed) GM >= 6 dB
#: and PM >= 35 deg (the issue asks it of loop shaping; nothing runs on a table without it).
LOOP_SHAPING_PEAK_DB = 3.0
LOOP_SHAPING_EXCESS_DB = 1.0
MIN_GAIN_MARGIN_DB = 6.0
MIN_PHASE_MARGIN_DEG = 35.0
LQG_PEAK_DB = 6.0


@dataclass(frozen=True)
class Check:
    """One acceptance check: what, the measured value, the limit, passed or not."""

    name: str
    value: float
    limit: str
    passed: bool

    def summary(self) -> dict:
        return {"name": self.name, "value": self.value, "limit": self.limit, "passed": self.passed}


@dataclass(frozen=True)
class ControllerDesign:
    """One designed controller: its realization, its sampled-loop analysis and its checks."""

    name: str
    rate_hz: float
    sensor_mask: np.ndarray
    A: np.ndarray = field(repr=False)
    B: np.ndarray = field(repr=False)
    C: np.ndarray = field(repr=False)
    D: np.ndarray = field(repr=False)
    B_w: np.ndarray = field(repr=False)
    analysis: LoopAnalysis | None = field(repr=False)
    checks: tuple[Check, ...]
    details: Any = field(repr=False, default=None)
    error: str | None = None
    notes: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.error is None and all(c.passed for c in self.checks)

    @property
    def failures(self) -> list[str]:
        out = [self.error] if self.error else []
        return out + [f"{c.name} = {c.value:.4g} (needs {c.limit})" for c in self.checks if not c.passed]

    def make(self, force_limit_N: float | None = None) -> StepController:
        if not self.ok:
            raise DesignError(f"design '{self.name}' failed its checks: {'; '.join(self.failures)}",
                              f"controllers.{SPEC_SECTION.get(self.name, self.name)}")
        held = slice(self.A.shape[0] - 4, self.A.shape[0]) if isinstance(self.details, ObserverDesign) else None
        return StepController(self.name, self.rate_hz, self.A, self.B, self.C, self.D, self.B_w,
                              self.sensor_mask, force_limit_N, held)


def _margin_checks(a: LoopAnalysis) -> list[Check]:
    out = []
    for i, m in enumerate(a.loop_at_a_time):
        out.append(Check(f"loop {i + 1} gain margin [dB]", m.gain_margin_db, f">= {MIN_GAIN_MARGIN_DB}",
                         m.gain_margin_db >= MIN_GAIN_MARGIN_DB))
        out.append(Check(f"loop {i + 1} phase margin [deg]", m.phase_margin_deg, f">= {MIN_PHASE_MARGIN_DEG}",
                         m.phase_margin_deg >= MIN_PHASE_MARGIN_DEG))
    return out


def checks_for(name: str, a: LoopAnalysis) -> tuple[Check, ...]:
    """The acceptance checks of design ``name`` on its analysis."""
    passive_peak = float(db(a.passive).max())
    c = [Check("spectral radius of the sampled loop", a.spectral_radius, "< 1", a.stable)]
    if name == "loop_shaping":
        c.append(Check("peak transmissibility [dB]", a.peak_db, f"<= {LOOP_SHAPING_PEAK_DB}",
                       a.peak_db <= LOOP_SHAPING_PEAK_DB))
        for f in (30.0, 100.0):
            excess = a.at_db(f) - a.passive_at_db(f)
            c.append(Check(f"transmissibility at {f:g} Hz above passive [dB]", excess,
                           f"<= {LOOP_SHAPING_EXCESS_DB}", excess <= LOOP_SHAPING_EXCESS_DB))
        c += _margin_checks(a)
    elif name == "pole_placement":
        c.append(Check("peak transmissibility [dB]", a.peak_db, f"< passive {passive_peak:.2f}",
                       a.peak_db < passive_peak))
        # Placement alone is fragile (a faster observer loses the margins first): nothing runs
        # on the table without them.
        c += _margin_checks(a)
    elif name == "lqg":
        c.append(Check("peak transmissibility [dB]", a.peak_db, f"<= {LQG_PEAK_DB}", a.peak_db <= LQG_PEAK_DB))
        # LQG has no guaranteed margins (Doyle 1978); it is the robust alternative to placement
        # only if it is checked to be one.
        c += _margin_checks(a)
    return tuple(c)


@dataclass(frozen=True)
class Designs:
    """All designs for one payload at one rate; see :func:`design_controllers`.

    Attributes
    ----------
    names : tuple of str
        ``("loop_shaping", "pole_placement", "lqg")``.
    designs : dict
        name -> :class:`ControllerDesign`.
    report : dict
        JSON-able: payload, rate, plant structure, per design margins, poles,
        transmissibility figures, checks and failures.
    """

    payload: str
    rate_hz: float
    sensor_mask: np.ndarray
    designs: dict[str, ControllerDesign]
    report: dict[str, Any] = field(repr=False)
    freqs_hz: np.ndarray = field(repr=False)
    passive: np.ndarray = field(repr=False)
    names: tuple[str, ...] = NAMES

    @property
    def ok(self) -> bool:
        """True when every design passed every check."""
        return all(d.ok for d in self.designs.values())

    def __getitem__(self, name: str) -> ControllerDesign:
        try:
            return self.designs[name]
        except KeyError:
            raise DesignError(f"no design named {name!r}; known: {', '.join(self.names)}") from None

    def make(self, name: str, force_limit_N: float | None = None) -> StepController | PassiveController:
        """A fresh step object of design ``name`` (or ``passive``).

        Raises
        ------
        DesignError
            If that design failed any of its checks (the message lists them).
        """
        if name == "passive":
            return PassiveController(self.rate_hz, self.sensor_mask)
        return self[name].make(force_limit_N)


def _finish(name: str, p: TableParameters, rate_hz: float, mask: np.ndarray, A, B, C, D, B_w, details,
            freqs: np.ndarray, plant, noise: float) -> ControllerDesign:
    a = analyze_loop(p, rate_hz, A, B, C, D, freqs_hz=freqs, plant=plant, sensor_noise_m_per_s2_rms=noise)
    return ControllerDesign(name, rate_hz, mask, A, B, C, D, B_w, a, checks_for(name, a), details)


#: Loop shaping: bandwidth factors tried in turn when the requested one fails (adapt_bandwidth).
LOOP_SHAPING_FACTORS = tuple(0.9**k for k in range(1, 9))
#: Observer: radius factors tried in turn (placement margins are not monotonic in the radius).
OBSERVER_FACTORS = (0.85, 1.2, 0.7, 1.4, 0.6, 1.7)
#: LQG: velocity-scale factors tried in turn (smaller: more skyhook, lower peak) (adapt_weights).
LQG_FACTORS = (0.7, 0.5, 0.35)


def _adapted(name: str, first: ControllerDesign, spec: Any, key: str, factors: tuple[float, ...],
             feasible: Any, build: Any) -> ControllerDesign:
    """First design that passes every check with ``spec.<key>`` scaled by one of ``factors``.

    ``first`` is the design at the requested value; it is returned (with its failures) when
    none of the alternatives passes. The design taken carries a note saying what was changed.
    """
    if first.ok:
        return first
    base = getattr(spec, key)
    for f in factors:
        value = base * f
        if not feasible(value):
            continue
        d = build(dataclasses.replace(spec, **{key: value}))
        if d.ok:
            note = (f"{key} changed from {base:g} to {value:.3g} to pass the checks "
                    f"(at {base:g}: {'; '.join(first.failures)})")
            return dataclasses.replace(d, notes=d.notes + (note,))
    return first


def _design(name: str, spec: Any, realize: Any, finish: Any, enabled: bool, key: str,
            factors: tuple[float, ...], feasible: Any) -> ControllerDesign:
    """Realize ``spec``, analyse and check it; if it fails and adaptation is ``enabled``, try
    ``spec.<key>`` scaled by ``factors`` (see :func:`_adapted`)."""
    def build(s: Any) -> ControllerDesign:
        det = realize(s)
        C, D = (det.C, det.D) if isinstance(det, LoopShapingDesign) else (det.C_k, det.D_k)
        return finish(name, det.A, det.B, C, D, det.B_w, det)

    first = build(spec)
    return _adapted(name, first, spec, key, factors, feasible, build) if enabled else first


def _failed(name: str, rate_hz: float, mask: np.ndarray, exc: Exception) -> ControllerDesign:
    z = np.zeros((0, 0))
    return ControllerDesign(name, rate_hz, mask, z, np.zeros((0, 4)), np.zeros((4, 0)), np.zeros((4, 4)),
                            np.zeros((0, 4)), None, (), None, str(exc))


def design_all(p: TableParameters, specs: ControllerSpecs, rate_hz: float, sensor_mask: np.ndarray | None = None,
               payload: str = "", freqs_hz: np.ndarray | None = None) -> Designs:
    """Design and check all three controllers for the plant ``p`` (see :func:`design_controllers`)."""
    mask = np.ones(4, dtype=bool) if sensor_mask is None else np.asarray(sensor_mask, dtype=bool).copy()
    if mask.shape != (4,) or mask.sum() < 3:
        raise DesignError(f"sensor_mask must have four entries with at least three sensors, got {mask.tolist()}")
    mask.setflags(write=False)
    freqs = default_freqs_hz(rate_hz) if freqs_hz is None else np.asarray(freqs_hz, dtype=float)
    plant = discrete_plant(p, rate_hz)
    out: dict[str, ControllerDesign] = {}
    with warnings.catch_warnings():
        # place_poles' robustness iteration may stop early; the poles are still exact (checked).
        warnings.simplefilter("ignore", UserWarning)
        noise = specs.sensor_noise_m_per_s2_rms
        ls, ob, lq = specs.loop_shaping, specs.observer, specs.lqg

        def finish(name: str, A, B, C, D, B_w, det) -> ControllerDesign:
            return _finish(name, p, rate_hz, mask, A, B, C, D, B_w, det, freqs, plant, noise)

        # name: (spec, realize, adapt?, key varied, factors, feasible value). Why these keys:
        # loop shaping - the 30/100 Hz targets bound the crossover from above, where depends
        # on the payload, and a lower crossover is still ample damping; pole placement -
        # margins move erratically with the poles, so radii on both sides are tried; LQG - a
        # heavier payload needs more skyhook (a smaller velocity scale) to keep the peak down.
        plans = {
            "loop_shaping": (ls, lambda s: design_loop_shaping(p, s, rate_hz, mask),
                             ls.adapt_bandwidth and ls.damping_Ns_per_m is None, "bandwidth_hz",
                             LOOP_SHAPING_FACTORS, lambda bw: ls.leak_hz < bw / 4 and ls.rolloff_hz > 2 * bw),
            "pole_placement": (ob, lambda s: design_observer(p, s, rate_hz, mask),
                               ob.adapt_bandwidth and ob.observer_poles_z is None, "observer_bandwidth_hz",
                               OBSERVER_FACTORS, lambda f: f < rate_hz / 4),
            "lqg": (lq, lambda s: design_lqg(p, s, rate_hz, noise, mask), lq.adapt_weights,
                    "velocity_scale_m_per_s", LQG_FACTORS, lambda v: True),
        }
        for name, (spec, realize, enabled, key, factors, feasible) in plans.items():
            try:
                out[name] = _design(name, spec, realize, finish, enabled, key, factors, feasible)
            except (DesignError, ValueError, np.linalg.LinAlgError) as exc:
                out[name] = _failed(name, rate_hz, mask, exc)
    passive = transmissibility(p, freqs)  # even when every design failed
    report = build_report(payload, rate_hz, mask, out, passive, freqs)
    return Designs(payload, rate_hz, mask, out, report, freqs, passive)


def design_controllers(cfg: Any, rate_hz: float = 2000.0, sensor_mask: np.ndarray | None = None) -> Designs:
    """Design loop shaping, pole placement (observer + state feedback) and LQG for a payload and check them.

    Parameters
    ----------
    cfg : avis.config.PayloadConfig
        The payload; its ``controllers`` section gives the specs, ``table`` the plant.
    rate_hz : float
        Loop rate [Hz]; every design is discretized for it and analysed with ZOH + one
        sample of delay.
    sensor_mask : ndarray of bool, shape (4,), optional
        False for a lost accelerometer: the designs then do not read it.

    Raises
    ------
    DesignError
        For a spec that cannot work at this rate; ``.key`` names the configuration key.
    """
    specs = specs_from_config(cfg, rate_hz)
    return design_all(cfg.table, specs, rate_hz, sensor_mask, cfg.name)


def build_report(payload: str, rate_hz: float, mask: np.ndarray, out: dict[str, ControllerDesign],
                 passive: np.ndarray | None, freqs: np.ndarray) -> dict[str, Any]:
    """The JSON-able report of :attr:`Designs.report` (numpy arrays inside; see cmd_common.to_jsonable)."""
    rep: dict[str, Any] = {"payload": payload, "rate_hz": float(rate_hz), "sensor_mask": mask.tolist(),
                           "ok": all(d.ok for d in out.values()), "designs": {}}
    if passive is not None:
        k = int(np.argmax(np.abs(passive)))
        rep["passive"] = {"peak_db": float(db(passive[k])), "peak_hz": float(freqs[k])}
    for name, d in out.items():
        r: dict[str, Any] = {"ok": d.ok, "failures": d.failures, "notes": list(d.notes),
                             "checks": [c.summary() for c in d.checks]}
        if d.analysis is not None:
            r.update(d.analysis.summary())
            r["n_states"] = int(d.A.shape[0])
        r.update(_details(d.details))
        rep["designs"][name] = r
    return to_jsonable(rep)


def _details(det: Any) -> dict[str, Any]:
    if isinstance(det, LoopShapingDesign):
        return {"design": {"bandwidth_hz": det.bandwidth_hz, "damping_Ns_per_m": det.damping_Ns_per_m,
                           "crossover_hz": det.crossover_hz,
                           "discretization": det.method, "sos": [s.tolist() for s in det.sos]}}
    if isinstance(det, ObserverDesign):
        zc, zo = np.asarray(det.controller_poles_z), np.asarray(det.observer_poles_z)
        return {"design": {"structure": det.structure.summary(),
                           "structure_continuous": det.continuous_structure.summary(),
                           "controller_poles_z": {"re": zc.real, "im": zc.imag},
                           "observer_poles_z": {"re": zo.real, "im": zo.imag}}}
    return {}
