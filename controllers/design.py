"""Design every controller for a payload, check each on the sampled loop, hand out step objects.

``design_controllers(cfg, rate_hz)`` is what the runtime (payload swap) and ``avis design``
call. A design that fails one of its checks stays in the report with the reasons but
:meth:`Designs.make` refuses to build it, so it never reaches the loop.
"""
from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from avis.jsonable import to_jsonable
from avis.plant import TableParameters, db, transmissibility

from avis.controllers import registry
from avis.controllers.checks import MIN_GAIN_MARGIN_DB, MIN_PHASE_MARGIN_DEG, Check, margin_checks, stability_check
from avis.controllers.registry import DesignContext, DesignEntry, Realization
from avis.controllers.sampled import LoopAnalysis, analyze_loop, default_freqs_hz, discrete_plant
from avis.controllers.spec import ControllerSpecs, DesignError, specs_from_config
from avis.controllers.step import PassiveController, StepControllerLike

__all__ = ["MIN_GAIN_MARGIN_DB", "MIN_PHASE_MARGIN_DEG", "Check", "ControllerDesign", "Designs", "build_report",
           "checks_for", "design_all", "design_controllers", "margin_checks", "names"]


def names() -> tuple[str, ...]:
    """The registered designs' names, in order (``loop_shaping``, ``pole_placement``, ``lqg``, ...)."""
    return registry.names()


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
    held_force_states: slice | None = None

    @property
    def ok(self) -> bool:
        return self.error is None and all(c.passed for c in self.checks)

    @property
    def failures(self) -> list[str]:
        out = [self.error] if self.error else []
        return out + [f"{c.name} = {c.value:.4g} (needs {c.limit})" for c in self.checks if not c.passed]

    def make(self, force_limit_N: float | None = None) -> StepControllerLike:
        """A fresh real-time step object of this design (its entry's ``make_step``).

        Parameters
        ----------
        force_limit_N : float, optional
            Clip of the output [N] (the step object then runs its own anti-windup).

        Raises
        ------
        DesignError
            If the design failed any of its checks (the message lists them).
        """
        e = registry.entry(self.name)
        if not self.ok:
            raise DesignError(f"design '{self.name}' failed its checks: {'; '.join(self.failures)}",
                              f"controllers.{e.section}")
        return e.make_step(self, force_limit_N)


def checks_for(name: str, a: LoopAnalysis) -> tuple[Check, ...]:
    """The acceptance checks of design ``name`` on its analysis: stability, then the design's own."""
    return (stability_check(a), *registry.entry(name).checks(a))


@dataclass(frozen=True)
class Designs:
    """All designs for one payload at one rate; see :func:`design_controllers`.

    Attributes
    ----------
    names : tuple of str
        The registered designs, in order (``("loop_shaping", "pole_placement", "lqg")`` built in).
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
    names: tuple[str, ...] = field(default_factory=names)

    @property
    def ok(self) -> bool:
        """True when every design passed every check."""
        return all(d.ok for d in self.designs.values())

    def __getitem__(self, name: str) -> ControllerDesign:
        try:
            return self.designs[name]
        except KeyError:
            raise DesignError(f"no design named {name!r}; known: {', '.join(self.names)}") from None

    def make(self, name: str, force_limit_N: float | None = None) -> StepControllerLike:
        """A fresh step object of design ``name`` (or ``passive``).

        Parameters
        ----------
        name : str
            A registered design's name (:attr:`names`), or ``passive`` for zero force.
        force_limit_N : float, optional
            Clip of the output [N] (the step object then runs its own anti-windup); not
            used by ``passive``.

        Returns
        -------
        StepControllerLike
            Not yet activated: the loop calls its ``activate`` when it takes over.

        Raises
        ------
        DesignError
            If that design failed any of its checks (the message lists them).
        """
        if name == "passive":
            return PassiveController(self.rate_hz, self.sensor_mask)
        return self[name].make(force_limit_N)


def _finish(entry: DesignEntry, ctx: DesignContext, r: Realization, freqs: np.ndarray, plant: Any) -> ControllerDesign:
    a = analyze_loop(ctx.table, ctx.rate_hz, r.A, r.B, r.C, r.D, freqs_hz=freqs, plant=plant,
                     sensor_noise_m_per_s2_rms=ctx.sensor_noise_m_per_s2_rms)
    held = None if entry.held_force_states is None else entry.held_force_states(r)
    checks = checks_for(entry.name, a)
    if entry.plant_checks is not None and a.stable:
        checks = checks + tuple(entry.plant_checks(ctx, r))
    return ControllerDesign(entry.name, ctx.rate_hz, ctx.sensor_mask, r.A, r.B, r.C, r.D, r.B_w, a,
                            checks, r.details, held_force_states=held)


def _adapted(entry: DesignEntry, first: ControllerDesign, spec: Any, rate_hz: float,
             build: Callable[[Any], ControllerDesign]) -> ControllerDesign:
    """First design that passes every check with ``spec.<key>`` scaled by one of the factors of
    the entry's adaptation.

    ``first`` is the design at the requested value; it is returned (with its failures) when
    none of the alternatives passes. The design taken carries a note saying what was changed.
    """
    ad = entry.adaptation
    if first.ok or ad is None:
        return first
    key = ad.key
    base = getattr(spec, key)
    for f in ad.factors:
        value = base * f
        if not ad.feasible(spec, value, rate_hz):
            continue
        d = build(dataclasses.replace(spec, **{key: value}))
        if d.ok:
            note = (f"{key} changed from {base:g} to {value:.3g} to pass the checks "
                    f"(at {base:g}: {'; '.join(first.failures)})")
            return dataclasses.replace(d, notes=d.notes + (note,))
    return first


def _design(entry: DesignEntry, ctx: DesignContext, spec: Any, freqs: np.ndarray, plant: Any) -> ControllerDesign:
    """Realize ``spec``, analyse and check it; if it fails and its adaptation is enabled, retry
    (see :func:`_adapted`)."""
    def build(s: Any) -> ControllerDesign:
        return _finish(entry, ctx, entry.design(ctx, s), freqs, plant)

    first = build(spec)
    if entry.adaptation is not None and entry.adaptation.enabled(spec):
        return _adapted(entry, first, spec, ctx.rate_hz, build)
    return first


def _failed(name: str, rate_hz: float, mask: np.ndarray, exc: Exception) -> ControllerDesign:
    z = np.zeros((0, 0))
    return ControllerDesign(name, rate_hz, mask, z, np.zeros((0, 4)), np.zeros((4, 0)), np.zeros((4, 4)),
                            np.zeros((0, 4)), None, (), None, str(exc))


def design_all(p: TableParameters, specs: ControllerSpecs, rate_hz: float, sensor_mask: np.ndarray | None = None,
               payload: str = "", freqs_hz: np.ndarray | None = None) -> Designs:
    """Design and check every registered controller for the plant ``p`` (see :func:`design_controllers`).

    Each registered design (avis.controllers.registry) is realized from its spec (loop shaping
    6.2.2, observer + pole placement 6.3, LQG), analysed on the sampled loop (ZOH + one sample
    of delay, avis.controllers.sampled) and checked; a design that raises or fails a check is
    kept with its reasons (:meth:`Designs.make` refuses it) and does not stop the others.

    Parameters
    ----------
    p : TableParameters
        The plant at the payload's working point.
    specs : ControllerSpecs
        Every design's spec, checked for ``rate_hz`` (:func:`specs_from_config`), and the
        sensor noise.
    rate_hz : float
        Loop rate [Hz] the designs are discretized for.
    sensor_mask : (4,) array of bool [-], optional
        False for a lost accelerometer (at most one); the designs then do not read it.
        Default: all four.
    payload : str
        Payload name, for the report.
    freqs_hz : ndarray, optional
        Grid for margins and transmissibility [Hz] (default :func:`default_freqs_hz`).

    Returns
    -------
    Designs

    Raises
    ------
    DesignError
        For a sensor mask that is not four entries with at least three sensors.
    """
    mask = np.ones(4, dtype=bool) if sensor_mask is None else np.asarray(sensor_mask, dtype=bool).copy()
    if mask.shape != (4,) or mask.sum() < 3:
        raise DesignError(f"sensor_mask must have four entries with at least three sensors, got {mask.tolist()}")
    mask.setflags(write=False)
    freqs = default_freqs_hz(rate_hz) if freqs_hz is None else np.asarray(freqs_hz, dtype=float)
    plant = discrete_plant(p, rate_hz)
    ctx = DesignContext(p, rate_hz, mask, specs.sensor_noise_m_per_s2_rms)
    entries = registry.designs()
    out: dict[str, ControllerDesign] = {}
    with warnings.catch_warnings():
        # place_poles' robustness iteration may stop early; the poles are still exact (checked).
        warnings.simplefilter("ignore", UserWarning)
        for e in entries:
            try:
                out[e.name] = _design(e, ctx, getattr(specs, e.section), freqs, plant)
            except (DesignError, ValueError, np.linalg.LinAlgError) as exc:
                out[e.name] = _failed(e.name, rate_hz, mask, exc)
    for e in entries:
        note = None if e.rate_note is None else e.rate_note(getattr(specs, e.section), rate_hz)
        if note is not None:
            out[e.name] = dataclasses.replace(out[e.name], notes=out[e.name].notes + (note,))
    passive = transmissibility(p, freqs)  # even when every design failed
    report = build_report(payload, rate_hz, mask, out, passive, freqs)
    return Designs(payload, rate_hz, mask, out, report, freqs, passive, tuple(e.name for e in entries))


def design_controllers(cfg: Any, rate_hz: float = 2000.0, sensor_mask: np.ndarray | None = None) -> Designs:
    """Design loop shaping, pole placement (observer + state feedback) and LQG for a payload and check them.

    Parameters
    ----------
    cfg : avis.config.PayloadConfig
        The payload; its ``controllers`` section gives the specs, ``table`` the plant.
    rate_hz : float
        Loop rate [Hz]; every design is discretized for it and analysed with ZOH + one
        sample of delay.
    sensor_mask : (4,) array of bool [-], optional
        False for a lost accelerometer (at most one): the designs then do not read it.
        Default: all four.

    Returns
    -------
    Designs
        Every registered design with its sampled-loop analysis, checks and report.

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
        report = registry.entry(name).report
        if report is not None and d.details is not None:
            r.update(report(d.details))
        rep["designs"][name] = r
    return to_jsonable(rep)
