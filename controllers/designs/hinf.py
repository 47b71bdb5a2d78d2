"""H-infinity design with the floor in its model (avis.controllers.hinf): spec, payload section, checks.

The synthesis needs slycot (the ``robust`` extra); without it the design is kept with the
message that names the extra and never reaches the loop, the other designs are unaffected.
Acceptance (issue 30): peak transmissibility <= +0.1 dB, >= 30 dB below passive at the passive
resonance, 30 and 100 Hz no worse than passive, the margins of every loop
(avis.controllers.checks), and, from the plant: balanced disk margins >= +-12 dB / +-60 deg per
loop and all loops at once (exact where slycot is, avis.controllers.disk_margins) and a stable
sampled loop on every PAIR of perturbations of the uncertainty set
(avis.controllers.robust_pairs).
"""
from __future__ import annotations

import functools
from typing import Any

import numpy as np

from avis.config.schema import Section
from avis.config.schema_controllers import opt

from avis.controllers.checks import Check, margin_checks
from avis.controllers.hinf import HinfSpec, design_hinf
from avis.controllers.registry import DesignContext, DesignEntry, Realization, register
from avis.controllers.sampled import LoopAnalysis

SECTION = "hinf"
_D = HinfSpec()

SCHEMA = Section(
    {
        "floor_corner_hz": opt("float", "corner of the floor model's critically damped heave/tilt [Hz]",
                               _D.floor_corner_hz, gt=0),
        "floor_accel_noise_m_per_s2": opt("float", "floor acceleration weight [m/s^2]",
                                          _D.floor_accel_noise_m_per_s2, gt=0),
        "force_noise_N": opt("float", "actuator force-noise weight [N] (larger: more robust at the plant input)",
                             _D.force_noise_N, gt=0),
        "sensor_noise_m_per_s2": opt("float", "accelerometer noise weight [m/s^2] (larger: lower bandwidth)",
                                     _D.sensor_noise_m_per_s2, gt=0),
        "displacement_scale_m": opt("float", "Bryson scale of the table's absolute displacement [m]",
                                    _D.displacement_scale_m, gt=0),
        "velocity_scale_m_per_s": opt("float", "Bryson scale of the table's absolute velocity [m/s]",
                                      _D.velocity_scale_m_per_s, gt=0),
        "force_scale_N": opt("float", "Bryson scale of the actuator forces [N]", _D.force_scale_N, gt=0),
        "gamma_backoff": opt("float", "gamma used / optimal gamma (> 1: the optimal controller is ill-conditioned)",
                             _D.gamma_backoff, gt=1),
        "reduced_order": opt("int", "states after control.balred (0: no reduction)", _D.reduced_order, ge=0),
        "design_mass_factor": opt("float", "payload mass and inertias of the plant synthesised on, x nominal (the "
                                  "uncertainty set's light member)", _D.design_mass_factor, gt=0),
        "extra_delay_s": opt("float", "transport delay designed for on top of the loop's 1.5 samples [s]",
                             _D.extra_delay_s, ge=0),
    },
    required=False,
)

PEAK_DB = 0.1
RESONANCE_REDUCTION_DB = 30.0
EXCESS_DB = 0.0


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
    for f in (30.0, 100.0):
        excess = a.at_db(f) - a.passive_at_db(f)
        out.append(Check(f"transmissibility at {f:g} Hz above passive [dB]", excess, f"<= {EXCESS_DB}",
                         excess <= EXCESS_DB))
    return out + margin_checks(a)


def plant_checks(ctx: DesignContext, r: Realization) -> list[Check]:
    """Disk margins per loop and all loops at once, and stability on every pair of perturbations."""
    return list(_plant_checks(ctx.table, ctx.rate_hz, ctx.sensor_noise_m_per_s2_rms, r.A.tobytes(), r.B.tobytes(),
                              r.C.tobytes(), r.D.tobytes(), r.A.shape[0]))


@functools.lru_cache(maxsize=32)
def _plant_checks(p: Any, rate_hz: float, noise: float, A: bytes, B: bytes, C: bytes, D: bytes,
                  n: int) -> tuple[Check, ...]:
    # Cached on the matrices' bytes: the same payload is checked once per process (~1 s).
    from avis.controllers.objectives import LoopEvaluator, Targets
    from avis.controllers.robust_pairs import pair_spectral_radii

    Am, Bm, Cm, Dm = (np.frombuffer(x).reshape(s) for x, s in ((A, (n, n)), (B, (n, 4)), (C, (4, n)), (D, (4, 4))))
    t = Targets()
    o = LoopEvaluator(p, rate_hz, 20.0, noise, n_freqs=400).evaluate(Am, Bm, Cm, Dm, robust=False)
    pairs = pair_spectral_radii(p, rate_hz, Am, Bm, Cm, Dm)
    worst = max(pairs, key=lambda k: pairs[k])
    gl, ga = t.disk_gain_margin_db, t.disk_phase_margin_deg
    return (Check("disk gain margin per loop [dB]", o.disk_gain_margin_loop_db, f">= {gl:g}",
                  o.disk_gain_margin_loop_db >= gl),
            Check("disk phase margin per loop [deg]", o.disk_phase_margin_loop_deg, f">= {ga:g}",
                  o.disk_phase_margin_loop_deg >= ga),
            Check(f"disk gain margin all loops [dB] ({o.disk_margin_all_method})", o.disk_gain_margin_all_db,
                  f">= {gl:g}", o.disk_gain_margin_all_db >= gl),
            Check("disk phase margin all loops [deg]", o.disk_phase_margin_all_deg, f">= {ga:g}",
                  o.disk_phase_margin_all_deg >= ga),
            Check(f"spectral radius, worst pair of perturbations ({worst})", pairs[worst], "< 1", pairs[worst] < 1.0))


def read_spec(values: dict, cfg: Any, rate_hz: float) -> HinfSpec:
    """The spec of a validated ``controllers.hinf`` section."""
    return HinfSpec(**values)


ENTRY = register(DesignEntry(
    name="hinf", label="H-infinity with floor model (MIMO)", section=SECTION, schema=SCHEMA, spec_type=HinfSpec,
    design=design, checks=checks, read_spec=read_spec, plant_checks=plant_checks,
    report=lambda det: det.report(), order=40))
