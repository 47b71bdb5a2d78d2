"""The H-infinity design's registry entry (avis.controllers.registry), registered on request only.

Its checks are issue 30's: peak transmissibility <= +0.1 dB, >= 30 dB below passive at the
passive resonance, 30 Hz >= 3 dB better than passive, 100 Hz no worse, and the margins of every
loop (avis.controllers.checks); stability over every pair of perturbations and the disk margins
all loops at once are figures of :func:`avis.controllers.comparison.compare` (they need the
plant, which a check on the loop analysis does not see).

It is NOT in avis.controllers.designs (whose modules register themselves on import): with the
weights below it misses its robustness targets on the shipped payloads (docs/controllers.md gives
the numbers), and a registered design that fails its checks would make every payload's design
report fail. :func:`register_hinf` registers it (a design, a mode ``hinf`` and the payload
section ``controllers.hinf``, all from the registry); moving this file into
controllers/designs/ makes that the default once it passes.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from avis.config.schema import Section
from avis.config.schema_controllers import opt

from avis.controllers.checks import Check, margin_checks
from avis.controllers.hinf import HinfSpec, design_hinf
from avis.controllers.registry import DesignContext, DesignEntry, Realization, register, unregister
from avis.controllers.sampled import LoopAnalysis

SECTION = "hinf"
_D = HinfSpec()

SCHEMA = Section(
    {
        "floor_corner_hz": opt("float", "corner of the floor model's critically damped heave/tilt [Hz]",
                               _D.floor_corner_hz, gt=0),
        "floor_accel_noise_m_per_s2": opt("float", "floor acceleration weight [m/s^2]",
                                          _D.floor_accel_noise_m_per_s2, gt=0),
        "force_noise_N": opt("float", "actuator force-noise weight [N]", _D.force_noise_N, gt=0),
        "sensor_noise_m_per_s2": opt("float", "accelerometer noise weight [m/s^2]", _D.sensor_noise_m_per_s2, gt=0),
        "displacement_scale_m": opt("float", "Bryson scale of the table's absolute displacement [m]",
                                    _D.displacement_scale_m, gt=0),
        "velocity_scale_m_per_s": opt("float", "Bryson scale of the table's absolute velocity [m/s]",
                                      _D.velocity_scale_m_per_s, gt=0),
        "force_scale_N": opt("float", "Bryson scale of the actuator forces [N]", _D.force_scale_N, gt=0),
        "gamma_backoff": opt("float", "gamma used / optimal gamma (> 1: the optimal controller is ill-conditioned)",
                             _D.gamma_backoff, gt=1),
        "reduced_order": opt("int", "states after control.balred (0: no reduction)", _D.reduced_order, ge=0),
        "delay_samples": opt("float", "loop delay the Pade approximant stands for [samples]", _D.delay_samples,
                             ge=0),
    },
    required=False,
)

PEAK_DB = 0.1
RESONANCE_REDUCTION_DB = 30.0
EXCESS_30HZ_DB = -3.0
EXCESS_100HZ_DB = 0.0


def design(ctx: DesignContext, spec: HinfSpec) -> Realization:
    """The H-infinity controller of ``spec`` (avis.controllers.hinf)."""
    det = design_hinf(ctx.table, spec, ctx.rate_hz, ctx.sensor_mask)
    return Realization(det.A, det.B, det.C, det.D, det.B_w, det)


def checks(a: LoopAnalysis) -> list[Check]:
    """Peak <= +0.1 dB, >= 30 dB below passive at the passive resonance, 30/100 Hz, and the margins."""
    f_res = float(a.freqs_hz[int(np.argmax(np.abs(a.passive)))])
    depth = a.passive_at_db(f_res) - a.at_db(f_res)
    out = [Check("peak transmissibility [dB]", a.peak_db, f"<= {PEAK_DB}", a.peak_db <= PEAK_DB),
           Check("below passive at the passive resonance [dB]", depth, f">= {RESONANCE_REDUCTION_DB}",
                 depth >= RESONANCE_REDUCTION_DB)]
    for f, limit in ((30.0, EXCESS_30HZ_DB), (100.0, EXCESS_100HZ_DB)):
        excess = a.at_db(f) - a.passive_at_db(f)
        out.append(Check(f"transmissibility at {f:g} Hz above passive [dB]", excess, f"<= {limit}", excess <= limit))
    return out + margin_checks(a)


ENTRY = DesignEntry(name="hinf", label="H-infinity with floor model (MIMO)", section=SECTION, schema=SCHEMA,
                    spec_type=HinfSpec, design=design, checks=checks, report=lambda det: det.report(), order=40)


def register_hinf() -> DesignEntry:
    """Register the H-infinity design (design, mode ``hinf``, payload section ``controllers.hinf``)."""
    return register(ENTRY)


def unregister_hinf() -> None:
    """Forget it again (a test that registered it)."""
    unregister(ENTRY.name)
