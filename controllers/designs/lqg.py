"""LQR + Kalman filter with floor motion in the disturbance model: spec, payload section, checks, entry.

The design itself is :func:`avis.controllers.state_feedback.design_lqg`. Acceptance: peak
transmissibility <= +6 dB and the margins of every loop (LQG has no guaranteed margins, Doyle
1978: it is the robust alternative to placement only if it is checked to be one).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from avis.config.schema import Section
from avis.config.schema_controllers import default_of, opt

from avis.controllers.checks import Check, margin_checks
from avis.controllers.registry import (KEY, Adaptation, DesignContext, DesignEntry, Realization, config_error,
                                       register, tuned_elsewhere, tuned_note)
from avis.controllers.sampled import LoopAnalysis

SECTION = "lqg"

SCHEMA = Section(
    {
        "displacement_scale_m": opt("float", "Bryson scale of the table's absolute displacement [m]", 1.0e-2, gt=0),
        "velocity_scale_m_per_s": opt("float", "Bryson scale of the table's absolute velocity [m/s]", 1.0e-3, gt=0),
        "force_scale_N": opt("float", "Bryson scale of each actuator force [N]", 1.0, gt=0),
        "floor_corner_hz": opt("float", "corner of the floor-motion model in the Kalman filter [Hz]", 4.0, gt=0),
        "floor_accel_noise_m_per_s2": opt("float", "intensity of the floor acceleration driving the floor model "
                                          "[m/s^2 rms per sample]", 1.0e-4, gt=0),
        "adapt_weights": opt("bool", "if the design fails a check, tighten velocity_scale_m_per_s (x0.7, x0.5, "
                             "x0.35) and take the first that passes", True),
        "force_noise_N": opt("float", "unmodelled force on each actuator [N rms per sample]", 1.0e-4, gt=0),
        "tuned_for_rate_hz": opt("float", "loop rate [Hz] the weights were tuned for (controllers/tuning_lqg.py); "
                                 "at another rate the five tuned weights fall back to their defaults; null: use "
                                 "them at any rate", None, gt=0, nullable=True),
    },
    required=False,
)


def _default(key: str) -> Any:
    return default_of(SCHEMA, key)


@dataclass(frozen=True)
class LqgSpec:
    """LQR + Kalman filter with floor motion in the disturbance model."""

    displacement_scale_m: float = _default("displacement_scale_m")
    velocity_scale_m_per_s: float = _default("velocity_scale_m_per_s")
    force_scale_N: float = _default("force_scale_N")
    floor_corner_hz: float = _default("floor_corner_hz")
    floor_accel_noise_m_per_s2: float = _default("floor_accel_noise_m_per_s2")
    force_noise_N: float = _default("force_noise_N")
    adapt_weights: bool = _default("adapt_weights")
    tuned_for_rate_hz: float | None = _default("tuned_for_rate_hz")


#: The LQG weights avis.controllers.tuning_lqg chooses (force_scale_N stays 1 N).
LQG_TUNED_KEYS = ("displacement_scale_m", "velocity_scale_m_per_s", "floor_corner_hz", "floor_accel_noise_m_per_s2",
                  "force_noise_N")
#: Acceptance: peak <= +6 dB.
LQG_PEAK_DB = 6.0
#: Velocity-scale factors tried in turn (smaller: more skyhook, lower peak) (adapt_weights).
LQG_FACTORS = (0.7, 0.5, 0.35)


def read_spec(values: dict, cfg: Any, rate_hz: float) -> LqgSpec:
    """The spec of a validated ``controllers.lqg`` section at ``rate_hz`` [Hz] (tuned weights hold
    only at the rate they were tuned for)."""
    raw = dict(values)
    if tuned_elsewhere(raw, rate_hz):
        for key in LQG_TUNED_KEYS + ("adapt_weights",):
            raw[key] = _default(key)
    return LqgSpec(**raw)


def check_spec(lq: LqgSpec, rate_hz: float, cfg: Any = None) -> LqgSpec:
    """``lq`` checked against the loop rate ``rate_hz`` [Hz].

    Raises
    ------
    DesignError
        Naming the key (a scale that is not positive, a floor corner near Nyquist).
    """
    nyq = rate_hz / 2.0
    base = f"{KEY}.{SECTION}"
    for name in ("displacement_scale_m", "velocity_scale_m_per_s", "force_scale_N", "floor_corner_hz",
                 "floor_accel_noise_m_per_s2", "force_noise_N"):
        v = getattr(lq, name)
        if not (np.isfinite(v) and v > 0):
            raise config_error(cfg, f"{base}.{name}", f"must be > 0, got {v}")
    if lq.floor_corner_hz >= nyq / 10:
        raise config_error(cfg, f"{base}.floor_corner_hz", f"must be well below Nyquist ({nyq} Hz), got "
                                                           f"{lq.floor_corner_hz}")
    return lq


def design(ctx: DesignContext, spec: LqgSpec) -> Realization:
    """The LQG controller of ``spec`` (avis.controllers.state_feedback)."""
    from avis.controllers.state_feedback import design_lqg

    det = design_lqg(ctx.table, spec, ctx.rate_hz, ctx.sensor_noise_m_per_s2_rms, ctx.sensor_mask)
    return Realization(det.A, det.B, det.C_k, det.D_k, det.B_w, det)


def checks(a: LoopAnalysis) -> list[Check]:
    """Peak <= +6 dB, and the margins."""
    return [Check("peak transmissibility [dB]", a.peak_db, f"<= {LQG_PEAK_DB}", a.peak_db <= LQG_PEAK_DB)] \
        + margin_checks(a)


def rate_note(spec: LqgSpec, rate_hz: float) -> str | None:
    """Says so when the file's weights were tuned for another rate (and the defaults are used)."""
    return tuned_note("LQG weights", spec.tuned_for_rate_hz, rate_hz)


# Why the velocity scale is varied: a heavier payload needs more skyhook (a smaller velocity
# scale) to keep the peak down.
ENTRY = register(DesignEntry(
    name="lqg", label="LQG with floor model (MIMO)", section=SECTION, schema=SCHEMA, spec_type=LqgSpec,
    design=design, checks=checks, read_spec=read_spec, check_spec=check_spec,
    adaptation=Adaptation("velocity_scale_m_per_s", LQG_FACTORS, enabled=lambda s: s.adapt_weights),
    report=lambda det: det.report(), rate_note=rate_note, held_force_states=lambda r: r.details.held_force_states,
    order=30))
