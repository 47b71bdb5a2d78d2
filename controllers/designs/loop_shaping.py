"""Decentralized skyhook loop shaping (seed 6.2.2): its spec, payload section, checks and entry.

The design itself (a lead/lag skyhook per collocated loop, discretized) is
:func:`avis.controllers.loop_shaping.design_loop_shaping`; docs/controllers.md describes it.
Acceptance: peak transmissibility <= +3 dB, 30 and 100 Hz no worse than passive + 1 dB, and the
margins of every loop (avis.controllers.checks).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from avis.config.schema import Section
from avis.config.schema_controllers import default_of, opt

from avis.controllers.checks import Check, margin_checks
from avis.controllers.registry import (KEY, Adaptation, DesignContext, DesignEntry, Realization, config_error,
                                       register, tuned_elsewhere, tuned_note)
from avis.controllers.sampled import LoopAnalysis

SECTION = "loop_shaping"

SCHEMA = Section(
    {
        "bandwidth_hz": opt("float", "crossover of each collocated skyhook loop on the diagonal of G_sys [Hz]", 15.0,
                            gt=0),
        "damping_Ns_per_m": opt("float", "skyhook damping per actuator [N s/m]; overrides bandwidth_hz", None, gt=0,
                                nullable=True),
        "leak_hz": opt("float", "corner of the integrator leak and of the high-pass that blocks accelerometer "
                       "offset [Hz]", 0.2, gt=0),
        "rolloff_hz": opt("float", "corner of the second-order low-pass above the active band [Hz]; null: "
                          "min(500 Hz, loop rate / 4)", None, gt=0, nullable=True),
        "rolloff_damping": opt("float", "damping ratio of the roll-off low-pass", 0.7, gt=0, le=2),
        "lead_zero_hz": opt("float", "zero of the phase lead (1 + s/w_z)/(1 + s/w_p) around the crossover [Hz]; "
                            "null: no lead", None, gt=0, nullable=True),
        "lead_pole_hz": opt("float", "pole of the phase lead [Hz], above lead_zero_hz; null: no lead", None, gt=0,
                            nullable=True),
        "tuned_for_rate_hz": opt("float", "loop rate [Hz] the values were tuned for (avis design --tune); at another "
                                 "rate bandwidth_hz, leak_hz, lead_*_hz, rolloff_hz and rolloff_damping fall back to "
                                 "their defaults; null: use them at any rate", None, gt=0, nullable=True),
        "discretization": opt("str", "tustin (prewarped at the crossover) or zoh", "tustin",
                              choices=("tustin", "zoh")),
        "adapt_bandwidth": opt("bool", "if the design at bandwidth_hz fails a check, lower the bandwidth in 10 % "
                               "steps (at most 8) until one passes", True),
        "twist_filter": opt("bool", "feed each loop the rigid-body fit of the four readings at its actuator "
                            "(removes the plate's twist, seed-notes item 5)", True),
    },
    required=False,
)


def _default(key: str) -> Any:
    return default_of(SCHEMA, key)


@dataclass(frozen=True)
class LoopShapingSpec:
    """Decentralized skyhook loop shaping (section 6.2.2); see docs/controllers.md."""

    bandwidth_hz: float = _default("bandwidth_hz")
    damping_Ns_per_m: float | None = _default("damping_Ns_per_m")
    leak_hz: float = _default("leak_hz")
    rolloff_hz: float | None = _default("rolloff_hz")  # None: see check_spec
    rolloff_damping: float = _default("rolloff_damping")
    lead_zero_hz: float | None = _default("lead_zero_hz")
    lead_pole_hz: float | None = _default("lead_pole_hz")
    tuned_for_rate_hz: float | None = _default("tuned_for_rate_hz")
    discretization: str = _default("discretization")
    twist_filter: bool = _default("twist_filter")
    adapt_bandwidth: bool = _default("adapt_bandwidth")


#: The loop-shaping keys avis.controllers.tuning chooses (and tuned_for_rate_hz guards).
TUNED_KEYS = ("bandwidth_hz", "leak_hz", "lead_zero_hz", "lead_pole_hz", "rolloff_hz", "rolloff_damping")
#: Roll-off corner when ``loop_shaping.rolloff_hz`` is not given (capped at rate / 4) [Hz].
AUTO_ROLLOFF_HZ = 500.0
#: Acceptance: peak <= +3 dB, 30/100 Hz no worse than passive + 1 dB.
LOOP_SHAPING_PEAK_DB = 3.0
LOOP_SHAPING_EXCESS_DB = 1.0
#: Bandwidth factors tried in turn when the requested one fails (adapt_bandwidth).
LOOP_SHAPING_FACTORS = tuple(0.9**k for k in range(1, 9))


def read_spec(values: dict, cfg: Any, rate_hz: float) -> LoopShapingSpec:
    """The spec of a validated ``controllers.loop_shaping`` section at ``rate_hz`` [Hz]."""
    raw = dict(values)
    if tuned_elsewhere(raw, rate_hz):
        # Tuned values hold for the rate they were tuned at (the hold, the delay and the corners
        # near Nyquist are part of what was tuned); at another rate the untuned structure stands in.
        for key in TUNED_KEYS:
            raw[key] = _default(key)
    return LoopShapingSpec(**raw)


def check_spec(ls: LoopShapingSpec, rate_hz: float, cfg: Any = None) -> LoopShapingSpec:
    """``ls`` checked against the loop rate ``rate_hz`` [Hz], the roll-off resolved.

    Raises
    ------
    DesignError
        Naming the key (a corner at or beyond Nyquist, a lag for a lead, ...).
    """
    nyq = rate_hz / 2.0
    base = f"{KEY}.{SECTION}"
    if ls.rolloff_hz is None:
        # Not given: 500 Hz, or a quarter of the rate for slow loops (never at Nyquist).
        ls = dataclasses.replace(ls, rolloff_hz=min(AUTO_ROLLOFF_HZ, rate_hz / 4.0))
    assert ls.rolloff_hz is not None
    for name in ("bandwidth_hz", "leak_hz", "rolloff_hz"):
        v = getattr(ls, name)
        if not (np.isfinite(v) and v > 0):
            raise config_error(cfg, f"{base}.{name}", f"must be a positive frequency, got {v}")
        if v >= nyq:
            raise config_error(cfg, f"{base}.{name}", f"{v} Hz is at or beyond the Nyquist frequency {nyq} Hz of "
                                                      f"the {rate_hz} Hz loop")
    if ls.damping_Ns_per_m is not None and not ls.damping_Ns_per_m > 0:
        raise config_error(cfg, f"{base}.damping_Ns_per_m", f"must be > 0 (a negative skyhook gain destabilizes), "
                                                            f"got {ls.damping_Ns_per_m}")
    if not ls.leak_hz < ls.bandwidth_hz / 4:
        raise config_error(cfg, f"{base}.leak_hz", f"must be below a quarter of bandwidth_hz ({ls.bandwidth_hz} Hz) "
                                                   f"so the skyhook acts in the active band, got {ls.leak_hz}")
    if not ls.rolloff_hz > 2 * ls.bandwidth_hz:
        raise config_error(cfg, f"{base}.rolloff_hz", f"must be above twice bandwidth_hz ({ls.bandwidth_hz} Hz), "
                                                      f"got {ls.rolloff_hz}")
    if (ls.lead_zero_hz is None) != (ls.lead_pole_hz is None):
        missing = "lead_pole_hz" if ls.lead_pole_hz is None else "lead_zero_hz"
        raise config_error(cfg, f"{base}.{missing}", "is needed too: a lead has a zero and a pole (or give neither)")
    if ls.lead_zero_hz is not None:
        for name in ("lead_zero_hz", "lead_pole_hz"):
            v = getattr(ls, name)
            if not (np.isfinite(v) and 0 < v < nyq):
                raise config_error(cfg, f"{base}.{name}", f"must be a positive frequency below the Nyquist "
                                                          f"frequency {nyq} Hz, got {v}")
        assert ls.lead_pole_hz is not None
        if not ls.lead_pole_hz > ls.lead_zero_hz:
            raise config_error(cfg, f"{base}.lead_pole_hz", f"must be above lead_zero_hz ({ls.lead_zero_hz} Hz): a "
                                                            f"pole below the zero is a lag, got {ls.lead_pole_hz}")
    if ls.discretization not in ("tustin", "zoh"):
        raise config_error(cfg, f"{base}.discretization", f"must be tustin or zoh, got {ls.discretization!r}")
    if not ls.rolloff_damping > 0:
        raise config_error(cfg, f"{base}.rolloff_damping", f"must be > 0, got {ls.rolloff_damping}")
    return ls


def design(ctx: DesignContext, spec: LoopShapingSpec) -> Realization:
    """The loop-shaping controller of ``spec`` (avis.controllers.loop_shaping)."""
    from avis.controllers.loop_shaping import design_loop_shaping

    det = design_loop_shaping(ctx.table, spec, ctx.rate_hz, ctx.sensor_mask)
    return Realization(det.A, det.B, det.C, det.D, det.B_w, det)


def checks(a: LoopAnalysis) -> list[Check]:
    """Peak <= +3 dB, 30/100 Hz no worse than passive + 1 dB, and the margins."""
    c = [Check("peak transmissibility [dB]", a.peak_db, f"<= {LOOP_SHAPING_PEAK_DB}", a.peak_db <= LOOP_SHAPING_PEAK_DB)]
    for f in (30.0, 100.0):
        excess = a.at_db(f) - a.passive_at_db(f)
        c.append(Check(f"transmissibility at {f:g} Hz above passive [dB]", excess, f"<= {LOOP_SHAPING_EXCESS_DB}",
                       excess <= LOOP_SHAPING_EXCESS_DB))
    return c + margin_checks(a)


def report(det: Any) -> dict[str, Any]:
    """Bandwidth, damping, crossover, discretization and sections of the design."""
    return {"design": {"bandwidth_hz": det.bandwidth_hz, "damping_Ns_per_m": det.damping_Ns_per_m,
                       "crossover_hz": det.crossover_hz,
                       "discretization": det.method, "sos": [s.tolist() for s in det.sos]}}


def rate_note(spec: LoopShapingSpec, rate_hz: float) -> str | None:
    """Says so when the file's values were tuned for another rate (and the defaults are used)."""
    return tuned_note("loop shaping", spec.tuned_for_rate_hz, rate_hz,
                      f" (avis design --tune --rate {rate_hz:g} tunes it for this rate)")


# Why the bandwidth is varied: the 30/100 Hz targets bound the crossover from above, where
# depends on the payload, and a lower crossover is still ample damping.
ENTRY = register(DesignEntry(
    name="loop_shaping", label="loop shaping (SISO)", section=SECTION, schema=SCHEMA, spec_type=LoopShapingSpec,
    design=design, checks=checks, read_spec=read_spec, check_spec=check_spec,
    adaptation=Adaptation("bandwidth_hz", LOOP_SHAPING_FACTORS,
                          enabled=lambda s: s.adapt_bandwidth and s.damping_Ns_per_m is None,
                          feasible=lambda s, bw, rate_hz: s.leak_hz < bw / 4 and s.rolloff_hz > 2 * bw),
    report=report, rate_note=rate_note, order=10))
