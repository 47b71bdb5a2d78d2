"""Everything a payload brings to the loop, designed and checked off the loop thread.

A :class:`ControllerBundle` is built from a validated payload file: the controllers of every
mode (designed and checked by avis.controllers), the force limits and the supervisor settings.
The loop installs a finished bundle at a tick boundary; building one never touches the loop,
so a payload swap whose design fails changes nothing.

Modes and the designs behind them: every active mode runs the design of the same name.

=================  ==============================================
mode               what it is
=================  ==============================================
``passive``        forces zero, the passive mounts alone
``loop_shaping``   decentralised SISO loop shaping (seed 6.2.2)
``pole_placement`` the seed's observer + pole placement (6.3.2-6.3.3)
``lqg``            centralised Kalman filter + LQR state feedback
``X+ff``           feedback X plus the model-based floor feedforward
                   (avis.controllers.feedforward): the actuators
                   also cancel the spring and damper forces the
                   measured floor motion b1..b4 injects
``loop_shaping     loop shaping plus the adaptive floor feedforward
+fxlms``           (avis.controllers.fxlms): the cancelling gains
                   learnt online from zero (filtered-x LMS)
=================  ==============================================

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

from avis.runtime.settings import LimitSettings, SupervisorSettings, limit_settings, supervisor_settings
from avis.errors import AvisError

#: mode -> design name in avis.controllers (None: no controller).
MODES: dict[str, str | None] = {
    "passive": None,
    "loop_shaping": "loop_shaping",
    "pole_placement": "pole_placement",
    "lqg": "lqg",
}
#: Feedforward mode -> (the feedback mode it runs with, the feedforward's kind).
FEEDFORWARD_MODES: dict[str, tuple[str, str]] = {
    **{f"{fb}+ff": (fb, "model") for fb in ("loop_shaping", "pole_placement", "lqg")},
    "loop_shaping+fxlms": ("loop_shaping", "fxlms"),
}
#: Other names a client may ask for -> the mode they select.
MODE_ALIASES: dict[str, str] = {"observer": "lqg", "observer+ff": "lqg+ff"}
#: Every mode a client may select -> the feedback design it runs (None: passive).
ALL_MODES: dict[str, str | None] = {**MODES, **{m: MODES[fb] for m, (fb, _) in FEEDFORWARD_MODES.items()}}
ACTIVE_MODES = tuple(m for m, d in ALL_MODES.items() if d is not None)
FEEDBACK_MODES = tuple(m for m, d in MODES.items() if d is not None)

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
        return ["passive"] + [m for m in ACTIVE_MODES if m in self.controllers
                              or (m in FEEDFORWARD_MODES and FEEDFORWARD_MODES[m][0] in self.controllers
                                  and FEEDFORWARD_MODES[m][1] in self.feedforward)]

    def summary(self) -> dict:
        return {"payload": self.cfg.name, "config": self.cfg.path, "rate_hz": self.rate_hz,
                "modes": self.available(), "unavailable": dict(self.errors),
                "fallbacks": sorted(f"{m}-without-{c}" for m, c in self.fallbacks),
                "force_limit_N": self.limits.force_limit_N, "slew_limit_N_per_s": self.limits.slew_limit_N_per_s,
                "ramp_time_s": self.supervisor.ramp_time_s}


def _make_all(designs: Any, errors: dict[str, str] | None) -> dict[str, Any]:
    out = {}
    for mode in FEEDBACK_MODES:
        try:
            out[mode] = designs.make(MODES[mode])
        except Exception as exc:  # DesignError, or a design the package does not offer
            if errors is not None:
                errors[mode] = f"design {MODES[mode]!r}: {exc}"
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
    try:
        from avis.controllers.feedforward import design_feedforward, feedforward_spec

        spec = feedforward_spec(cfg)
        bundle.feedforward["model"] = design_feedforward(cfg.table, rate_hz, spec)
    except Exception as exc:  # DesignError: the +ff modes are unavailable, the others run
        for mode in FEEDFORWARD_MODES:
            errors[mode] = f"floor feedforward: {exc}"
    else:
        try:
            from avis.controllers.fxlms import FxlmsFeedforward, FxlmsSpec

            if "loop_shaping" in controllers:
                bundle.feedforward["fxlms"] = FxlmsFeedforward(cfg.table, rate_hz, controllers["loop_shaping"],
                                                               FxlmsSpec(prefilter=spec))
        except Exception as exc:
            errors["loop_shaping+fxlms"] = f"adaptive feedforward: {exc}"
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
