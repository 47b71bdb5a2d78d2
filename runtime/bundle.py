"""Everything a payload brings to the loop, designed and checked off the loop thread.

A :class:`ControllerBundle` is built from a validated payload file: the controllers of every
mode (designed and checked by avis.controllers), the force limits and the supervisor settings.
The loop installs a finished bundle at a tick boundary; building one never touches the loop,
so a payload swap whose design fails changes nothing.

Modes (avis.runtime.modes): ``passive`` (forces zero, the passive mounts alone), every
registered design alone (the mode has the design's name: ``loop_shaping``, ``pole_placement``,
``lqg``, ...) and every design composed with a chained stage kind of avis.runtime.stages
(``X+ff``: feedback X plus the model-based floor feedforward; ``loop_shaping+fxlms``: loop
shaping plus the adaptive floor feedforward learnt online from zero). The tables below are
re-exported live views of those registries.

A ``+ff`` mode needs a driver with floor sensors; when a floor sensor fails the loop fades the
feedforward out and carries on in the feedback mode X alone (:data:`FEEDFORWARD_MODES`).

``observer`` is accepted at the socket and the command line as an alias of ``lqg`` (what the
name meant before modes and designs shared names; :data:`MODE_ALIASES`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from avis.config import PayloadConfig

from avis.runtime.modes import (ACTIVE_MODES, ALL_MODES, FEEDBACK_MODES, FEEDFORWARD_MODES, MODE_ALIASES, MODES,
                                modes, stage_kinds)
from avis.runtime.settings import LimitSettings, SupervisorSettings, limit_settings, supervisor_settings
from avis.errors import AvisError

__all__ = ["ACTIVE_MODES", "ALL_MODES", "FEEDBACK_MODES", "FEEDFORWARD_MODES", "MODES", "MODE_ALIASES",
           "ControllerBundle", "Designer", "SwapError", "default_designer", "prepare_bundle"]

#: designer(cfg, rate_hz, sensor_mask) -> designs with ``.make(name)``, ``.report``, ``.ok``.
Designer = Callable[[PayloadConfig, float, "np.ndarray | None"], Any]


class SwapError(AvisError):
    """A payload cannot be installed; the message says why. Nothing was changed."""


def default_designer(cfg: PayloadConfig, rate_hz: float, sensor_mask: np.ndarray | None) -> Any:
    from avis.controllers import design_controllers

    return design_controllers(cfg, rate_hz=rate_hz, sensor_mask=sensor_mask)


@dataclass
class ControllerBundle:
    """A payload ready to run.

    Attributes
    ----------
    cfg : PayloadConfig
    rate_hz : float
        Loop rate the controllers were designed for [Hz].
    limits : LimitSettings
    supervisor : SupervisorSettings
    controllers : dict
        Mode -> step controller, for the modes whose design passed its checks.
    errors : dict
        Mode -> why it is not available.
    fallbacks : dict
        (mode, lost channel 1..4) -> step controller that does not use that sensor
        (built only when ``supervisor.sensor_fallback`` is on).
    report : dict
        The designs' JSON-able report.
    feedforward : dict
        Feedforward kind (``model``) -> its step object, fed with the floor accelerations.
    """

    cfg: PayloadConfig
    rate_hz: float
    limits: LimitSettings
    supervisor: SupervisorSettings
    controllers: dict[str, Any] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    fallbacks: dict[tuple[str, int], Any] = field(default_factory=dict)
    report: Any = None
    feedforward: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.cfg.name

    def available(self) -> list[str]:
        """The modes this payload can run: passive, each design that passed, each composed stage built."""
        out = ["passive"]
        for name, m in modes().items():
            if m.design is None:
                continue
            if m.stage is None and name in self.controllers:
                out.append(name)
            elif m.stage is not None and m.design in self.controllers and m.stage.kind in self.feedforward:
                out.append(name)
        return out

    def summary(self) -> dict:
        return {"payload": self.cfg.name, "config": self.cfg.path, "rate_hz": self.rate_hz,
                "modes": self.available(), "unavailable": dict(self.errors),
                "fallbacks": sorted(f"{m}-without-{c}" for m, c in self.fallbacks),
                "force_limit_N": self.limits.force_limit_N, "slew_limit_N_per_s": self.limits.slew_limit_N_per_s,
                "ramp_time_s": self.supervisor.ramp_time_s}


def _make_all(designs: Any, errors: dict[str, str] | None) -> dict[str, Any]:
    out = {}
    for mode in FEEDBACK_MODES:  # a design alone: the mode has the design's name
        try:
            out[mode] = designs.make(mode)
        except Exception as exc:  # DesignError, or a design the package does not offer
            if errors is not None:
                errors[mode] = f"design {mode!r}: {exc}"
    return out


def prepare_bundle(cfg: PayloadConfig, rate_hz: float, designer: Designer = default_designer) -> ControllerBundle:
    """Design and check every mode's controller for ``cfg`` at ``rate_hz`` (slow; off the loop).

    Raises
    ------
    SwapError
        When no active mode's design passes its checks.
    """
    try:
        designs = designer(cfg, rate_hz, None)
    except Exception as exc:
        raise SwapError(f"{cfg.path}: controller design failed: {exc}") from exc
    errors: dict[str, str] = {}
    controllers = _make_all(designs, errors)
    if not controllers:
        raise SwapError(f"{cfg.path}: no controller passed its checks: "
                        + "; ".join(f"{m}: {e}" for m, e in errors.items()))
    sup = supervisor_settings(cfg)
    bundle = ControllerBundle(cfg=cfg, rate_hz=rate_hz, limits=limit_settings(cfg), supervisor=sup,
                              controllers=controllers, errors=errors, report=getattr(designs, "report", None))
    _build_stages(bundle, cfg, rate_hz)
    if sup.sensor_fallback:
        for ch in range(1, 5):
            mask = np.ones(4, dtype=bool)
            mask[ch - 1] = False
            try:
                fb = designer(cfg, rate_hz, mask)
            except Exception:
                continue  # no fallback for this channel: losing it is a fault
            for mode, ctrl in _make_all(fb, None).items():
                bundle.fallbacks[(mode, ch)] = ctrl
    return bundle


def _build_stages(bundle: ControllerBundle, cfg: PayloadConfig, rate_hz: float) -> None:
    """Build every chained stage kind for the payload; a kind that cannot be built makes its
    modes (and those of the kinds that need it) unavailable, saying why."""
    failed: set[str] = set()
    all_modes = modes()
    for stage in stage_kinds():
        if any(k in failed or k not in bundle.feedforward for k in stage.needs):
            if any(k in failed for k in stage.needs):
                failed.add(stage.kind)
            continue
        try:
            built = stage.build(cfg, rate_hz, bundle.controllers, bundle.feedforward)
        except Exception as exc:  # DesignError: these modes are unavailable, the others run
            failed.add(stage.kind)
            for name, m in all_modes.items():
                if m.stage is not None and _depends(m.stage.kind, stage.kind):
                    bundle.errors[name] = f"{stage.what}: {exc}"
            continue
        if built is not None:
            bundle.feedforward[stage.kind] = built


def _depends(kind: str, on: str) -> bool:
    """True when stage kind ``kind`` is ``on`` or needs it (through other kinds)."""
    if kind == on:
        return True
    by_kind = {s.kind: s for s in stage_kinds()}
    s = by_kind.get(kind)
    return s is not None and any(_depends(k, on) for k in s.needs)
