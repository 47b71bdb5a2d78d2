"""Observer + pole-placement state feedback (seed 6.3.2-6.3.3): spec, payload section, checks, entry.

The design itself is :func:`avis.controllers.state_feedback.design_observer`. The design is
configured by its observer poles, so its payload section is ``controllers.observer`` (the name
the section had before designs and modes shared names; kept so existing payload files read as
before). Acceptance: peak transmissibility below passive, and the margins of every loop.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from avis.config.schema import Section
from avis.config.schema_controllers import default_of, opt
from avis.plant import db

from avis.controllers.checks import Check, margin_checks
from avis.controllers.registry import (KEY, Adaptation, DesignContext, DesignEntry, Realization, config_error,
                                       register)
from avis.controllers.sampled import LoopAnalysis

SECTION = "observer"

SCHEMA = Section(
    {
        "observer_bandwidth_hz": opt("float", "radius of the observer's continuous poles [Hz] (all at the same "
                                     "distance from the origin, seed 6.3.2)", 12.0, gt=0),
        "observer_damping": opt("float", "smallest damping ratio of the observer poles", 0.7, gt=0, le=1),
        "controller_pole_ratio": opt("float", "observer pole / controller pole ratio (seed 6.3.3: 3)", 3.0, gt=1),
        "adapt_bandwidth": opt("bool", "if the design at observer_bandwidth_hz fails a check, try radii 0.6-1.7 "
                               "times it and take the first that passes", True),
        "observer_poles_z_re": opt("float_list", "explicit discrete observer poles, real parts (6 values, conjugate "
                                   "pairs; overrides bandwidth)", None, nullable=True, length=6),
        "observer_poles_z_im": opt("float_list", "explicit discrete observer poles, imaginary parts", None,
                                   nullable=True, length=6),
    },
    required=False,
)


def _default(key: str) -> Any:
    return default_of(SCHEMA, key)


@dataclass(frozen=True)
class ObserverSpec:
    """Observer + pole-placement state feedback (sections 6.3.2-6.3.3)."""

    observer_bandwidth_hz: float = _default("observer_bandwidth_hz")
    observer_damping: float = _default("observer_damping")
    controller_pole_ratio: float = _default("controller_pole_ratio")
    adapt_bandwidth: bool = _default("adapt_bandwidth")
    observer_poles_z: tuple[complex, ...] | None = None


#: Radius factors tried in turn (placement margins are not monotonic in the radius).
OBSERVER_FACTORS = (0.85, 1.2, 0.7, 1.4, 0.6, 1.7)


def _explicit_poles(cfg: Any, re: list[float] | None, im: list[float] | None) -> tuple[complex, ...] | None:
    key = f"{KEY}.{SECTION}.observer_poles_z"
    if re is None and im is None:
        return None
    if re is None or im is None:
        missing = "re" if re is None else "im"
        raise config_error(cfg, f"{key}_{missing}", "is needed too: give real and imaginary parts together")
    return tuple(complex(a, b) for a, b in zip(re, im))


def read_spec(values: dict, cfg: Any, rate_hz: float) -> ObserverSpec:
    """The spec of a validated ``controllers.observer`` section (explicit poles as complex)."""
    raw = dict(values)
    re, im = raw.pop("observer_poles_z_re"), raw.pop("observer_poles_z_im")
    return ObserverSpec(**raw, observer_poles_z=_explicit_poles(cfg, re, im))


def _conjugate_closed(p: np.ndarray) -> bool:
    remaining = list(p)
    while remaining:
        z = remaining.pop(0)
        if abs(z.imag) < 1e-12:
            continue
        j = int(np.argmin([abs(w - np.conj(z)) for w in remaining])) if remaining else -1
        if j < 0 or abs(remaining[j] - np.conj(z)) > 1e-9 * max(1.0, abs(z)):
            return False
        remaining.pop(j)
    return True


def check_spec(ob: ObserverSpec, rate_hz: float, cfg: Any = None) -> ObserverSpec:
    """``ob`` checked against the loop rate ``rate_hz`` [Hz].

    Raises
    ------
    DesignError
        Naming the key (a radius beyond a quarter of the rate, an unstable or repeated pole, ...).
    """
    nyq = rate_hz / 2.0
    base = f"{KEY}.{SECTION}"
    if not (ob.observer_bandwidth_hz > 0 and ob.observer_bandwidth_hz < nyq / 2):
        raise config_error(cfg, f"{base}.observer_bandwidth_hz", f"must be in (0, {nyq / 2}) Hz (a quarter of the "
                                                                 f"loop rate), got {ob.observer_bandwidth_hz}")
    if not 0 < ob.observer_damping <= 1:
        raise config_error(cfg, f"{base}.observer_damping", f"must be in (0, 1], got {ob.observer_damping}")
    if not ob.controller_pole_ratio > 1:
        raise config_error(cfg, f"{base}.controller_pole_ratio", f"must be > 1 (the observer must be faster than the "
                                                                 f"state feedback), got {ob.controller_pole_ratio}")
    if ob.observer_poles_z is not None:
        p = np.asarray(ob.observer_poles_z)
        for i, z in enumerate(p):
            if not abs(z) < 1:
                raise config_error(cfg, f"{base}.observer_poles_z_re", f"pole {i} = {z:.4g} has |z| = {abs(z):.4g} "
                                   f">= 1: a discrete pole on or outside the unit circle is unstable")
        for i, z in enumerate(p):
            mult = int(np.sum(np.abs(p - z) < 1e-9))
            if mult > 3:
                raise config_error(cfg, f"{base}.observer_poles_z_re", f"pole {i} = {z:.4g} is repeated {mult} "
                                   f"times; multiplicity may not exceed rank C = 3 (seed 6.3.3)")
        if not _conjugate_closed(p):
            raise config_error(cfg, f"{base}.observer_poles_z_im", "complex poles must come in conjugate pairs")
    return ob


def design(ctx: DesignContext, spec: ObserverSpec) -> Realization:
    """The observer + pole-placement controller of ``spec`` (avis.controllers.state_feedback)."""
    from avis.controllers.state_feedback import design_observer

    det = design_observer(ctx.table, spec, ctx.rate_hz, ctx.sensor_mask)
    return Realization(det.A, det.B, det.C_k, det.D_k, det.B_w, det)


def checks(a: LoopAnalysis) -> list[Check]:
    """Peak below passive, and the margins."""
    passive_peak = float(db(a.passive).max())
    # Placement alone is fragile (a faster observer loses the margins first): nothing runs on
    # the table without them.
    return [Check("peak transmissibility [dB]", a.peak_db, f"< passive {passive_peak:.2f}",
                  a.peak_db < passive_peak)] + margin_checks(a)


# Why the radius is varied on both sides: margins move erratically with the poles.
ENTRY = register(DesignEntry(
    name="pole_placement", label="observer + pole placement (MIMO)", section=SECTION, schema=SCHEMA,
    spec_type=ObserverSpec, design=design, checks=checks, read_spec=read_spec, check_spec=check_spec,
    adaptation=Adaptation("observer_bandwidth_hz", OBSERVER_FACTORS,
                          enabled=lambda s: s.adapt_bandwidth and s.observer_poles_z is None,
                          feasible=lambda s, f, rate_hz: f < rate_hz / 4),
    report=lambda det: det.report(), held_force_states=lambda r: r.details.held_force_states, order=20))
