"""What a simulated plant really is: its exact sampled frequency response and its truth report.

The FRF is the sampled-data response of the plant's augmented continuous model
(avis.drivers.sim.model) through the one implementation the identification and the diagnosis
use too, :func:`avis.plant.sampled.sampled_frf`: force commands held over each sample (ZOH)
and delayed by the ``time_delay`` effects, the floor acceleration linear between its samples
(first-order hold), readings the mean over the interval just ended (the simulator's
integrating ADC). The time-domain step (avis.drivers.sim.plant) is its own, independent
discretisation; the tests hold the two against each other.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from avis.plant.sampled import sampled_frf

from avis.drivers.sim.model import IN_A, IN_F

if TYPE_CHECKING:  # pragma: no cover
    from avis.drivers.sim.plant import SimulatedPlant


def plant_frf(plant: "SimulatedPlant", freqs_hz: np.ndarray, source: str = "force") -> np.ndarray:
    """Exact frequency response of the sampled linear plant, the one ``plant.run`` produces.

    From the recorded force u[n] (``source="force"``) or the floor acceleration samples
    (``source="floor"``, one column per spring) to the readings [y1..y4, b1..b4] of the same
    row, without noise, quantization and saturation; nonlinear forces left out.

    Returns
    -------
    ndarray, complex, shape (nf, 8, 4)
    """
    mdl = plant.model
    C = np.vstack([mdl.C_y, mdl.C_b])
    D = np.vstack([mdl.D_y, mdl.D_b])
    if source == "force":
        cols, hold, delay = IN_F, "zoh", plant.delay_s - plant.row_advance * plant.period_s
    elif source == "floor":
        if plant.row_advance or plant.settings.adc != "integrating":
            raise ValueError("the floor FRF is given for the integrating ADC without a negative timing offset")
        cols, hold, delay = IN_A, "foh", 0.0
    else:
        raise ValueError(f"source must be force or floor, got {source!r}")
    f = np.asarray(freqs_hz, dtype=float)
    H = sampled_frf(mdl.A, mdl.B[:, cols], C, D[:, cols], f, plant.rate_hz, delay_s=delay, adc=plant.settings.adc,
                    hold=hold)
    for chan, skew_samples in plant.terms.skews:
        if source != "force":
            raise ValueError("the floor FRF is given without channel skew")
        # A reading d samples late is, by time invariance, that much more delay on the forces.
        i = chan - 1
        H[:, i] = sampled_frf(mdl.A, mdl.B[:, cols], C[i:i + 1], D[i:i + 1, cols], f, plant.rate_hz,
                              delay_s=delay + skew_samples * plant.period_s, adc=plant.settings.adc,
                              hold=hold)[:, 0]
    return H


def truth_report(plant: "SimulatedPlant") -> dict[str, Any]:
    """What the plant really is, as plain data (for a recording's ``truth:`` key)."""
    p = plant.model.table
    settings = plant.settings
    d = settings.truth_dict()
    d["table"] = {
        "spring_stiffness_N_per_m": [float(v) for v in p.springs_N_per_m],
        "actuator_stiffness_N_per_m": p.actuator_stiffness_N_per_m,
        "actuator_damping_Ns_per_m": p.actuator_damping_Ns_per_m,
        "mass_kg": p.mass_kg, "inertia_xx_kgm2": p.inertia_xx_kgm2, "inertia_yy_kgm2": p.inertia_yy_kgm2,
        "com_x_m": p.com_x_m, "com_y_m": p.com_y_m,
    }
    d["sensors"] = {"noise_m_per_s2_rms": plant.noise_m_per_s2_rms, "adc_step_m_per_s2": plant.adc_step_m_per_s2,
                    "range_m_per_s2": plant.range_m_per_s2, "quantize": settings.quantize}
    d["saturation_N"] = plant.saturation_N
    d["measurement"] = {"adc": settings.adc, "timing_offset_samples": plant.offset_samples,
                        "antialias_hz": plant.terms.antialias_hz, "antialias_order": plant.terms.antialias_order}
    if plant.model.flex_modal_mass_kg is not None:
        d["plate_flex_modal_mass_kg"] = plant.model.flex_modal_mass_kg
    d.update(plant.nonlinear_truth)  # what the force laws resolved (friction's stick velocity)
    d["floor"] = {"kind": settings.floor.kind, "level_m_per_s2_rms": settings.floor.level_m_per_s2_rms,
                  "pattern": settings.floor.pattern}
    return d
