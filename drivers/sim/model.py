"""The simulated plant's continuous-time model: the payload's true table plus the effects on.

The augmented model itself (the seed's table with every linear effect of the catalogue, the
floor states and the nonlinear force inputs) is built once, in avis.plant.augmented, for the
simulator and the diagnosis alike; here the simulator's settings are mapped onto it: the true
parameters (truth overrides, ``com_offset``: eq. 21 with the CoM term of
avis.plant.model.mass_matrix; with a load-dependent spring law the springs sit at the true
loads' working points, section 4.2) and the linear effects. Nonlinear forces are computed from
the signals ``C_nl x`` by avis.drivers.sim.nonlinear; the delay is handled by the exact split
of the sample interval (avis.drivers.sim.step_map).
"""
from __future__ import annotations

import numpy as np

from avis.plant import TableParameters, static_state
from avis.plant.augmented import IN_A, IN_F, IN_G, N_INPUTS, AugmentedModel, LinearEffects, augmented_model
from avis.plant.sampled import hold_blocks

from avis.drivers.sim.settings import SimSettings

__all__ = ["IN_A", "IN_F", "IN_G", "N_INPUTS", "AugmentedModel", "build_model", "discretize", "linear_effects",
           "true_table"]

#: Exact step over h for held or linearly ramping inputs (avis.plant.sampled.hold_blocks).
discretize = hold_blocks


def true_table(cfg, settings: SimSettings) -> TableParameters:
    """The plant's true parameters: the payload's table with truth overrides and ``com_offset``.

    With a load-dependent spring law (section 4.2) a different true mass or centre of mass puts
    every spring at its own working point; an explicit true stiffness wins over the law.
    """
    table = cfg.table
    changes = settings.truth.as_dict()
    for e in settings.effect("com_offset"):
        changes["com_x_m"], changes["com_y_m"] = e.x_m, e.y_m
    if not changes:
        return table
    new = table.with_(**changes)
    law = getattr(cfg, "spring_law", None)
    if "spring_stiffness_N_per_m" not in changes and law is not None and law.law != "constant":
        new = new.with_(spring_stiffness_N_per_m=tuple(static_state(new, law).stiffness_N_per_m))
    return new


def linear_effects(settings: SimSettings) -> LinearEffects:
    """The settings' linear effects in the terms of avis.plant.augmented."""
    gains_a, gains_s = np.ones(4), np.ones(4)
    for e in settings.effect("actuator_gain"):
        gains_a[e.channel - 1] = e.gain
    for e in settings.effect("sensor_gain"):
        gains_s[e.channel - 1] = e.gain
    flex = settings.effect("plate_flex")
    lag = settings.effect("actuator_lag")
    hp = settings.effect("sensor_highpass")
    return LinearEffects(
        flex_frequency_hz=flex[0].frequency_hz if flex else None,
        flex_damping_ratio=flex[0].damping_ratio if flex else 0.0,
        flex_modal_mass_kg=flex[0].modal_mass_kg if flex else None,
        actuator_gains=tuple(gains_a.tolist()), sensor_gains=tuple(gains_s.tolist()),  # type: ignore[arg-type]
        lag_corner_hz=lag[0].corner_hz if lag else None,
        highpass_corner_hz=hp[0].corner_hz if hp else None,
        floor_highpass_hz=settings.floor.highpass_hz)


def build_model(cfg, settings: SimSettings) -> AugmentedModel:
    """Assemble the augmented continuous-time model for a payload and simulation settings."""
    return augmented_model(true_table(cfg, settings), linear_effects(settings))
