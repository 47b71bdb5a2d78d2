"""The simulated plant's continuous-time model: the payload's true table plus the effects on.

The augmented model itself (the seed's table with every linear effect of the catalogue, the
floor states and the nonlinear force inputs) is built once, in avis.plant.augmented, for the
simulator and the diagnosis alike; here the simulator's settings are mapped onto it: the true
parameters (truth overrides and the effects' table changes, e.g. ``com_offset``: eq. 21 with
the CoM term of avis.plant.model.mass_matrix; with a load-dependent spring law the springs sit
at the true loads' working points, section 4.2) and the linear effects, as each effect's own
``simulate`` hook (avis.plant.effects) puts them into :class:`~avis.plant.effects.terms.SimTerms`.
Nonlinear forces are computed from the signals ``C_nl x`` by avis.drivers.sim.nonlinear; the
delay is handled by the exact split of the sample interval (avis.drivers.sim.step_map).
"""
from __future__ import annotations

from avis.plant import TableParameters, static_state
from avis.plant.augmented import IN_A, IN_F, IN_G, N_INPUTS, AugmentedModel, LinearEffects, augmented_model
from avis.plant.effects.terms import SimTerms
from avis.plant.sampled import hold_blocks

from avis.drivers.sim.settings import SimSettings

__all__ = ["IN_A", "IN_F", "IN_G", "N_INPUTS", "AugmentedModel", "build_model", "discretize", "linear_effects",
           "sim_terms", "true_table"]

#: Exact step over h for held or linearly ramping inputs (avis.plant.sampled.hold_blocks).
discretize = hold_blocks


def sim_terms(settings: SimSettings) -> SimTerms:
    """What the settings' effects ask of the simulator: each effect's own ``simulate`` hook
    (avis.plant.effects), in the order the settings list them.

    Parameters
    ----------
    settings : SimSettings

    Returns
    -------
    SimTerms
        Table changes, augmented-model fields, delay [s], offset [samples], force clip [N],
        reading skews.
    """
    terms = SimTerms()
    for e in settings.effects:
        e.simulate(terms)
    return terms


def true_table(cfg, settings: SimSettings, terms: SimTerms | None = None) -> TableParameters:
    """The plant's true parameters: the payload's table with truth overrides and the effects'
    table changes (``com_offset``).

    With a load-dependent spring law (section 4.2) a different true mass or centre of mass puts
    every spring at its own working point; an explicit true stiffness wins over the law.
    """
    table = cfg.table
    changes = settings.truth.as_dict()
    changes.update((terms or sim_terms(settings)).table)
    if not changes:
        return table
    new = table.with_(**changes)
    law = getattr(cfg, "spring_law", None)
    if "spring_stiffness_N_per_m" not in changes and law is not None and law.law != "constant":
        new = new.with_(spring_stiffness_N_per_m=tuple(static_state(new, law).stiffness_N_per_m))
    return new


def linear_effects(settings: SimSettings, terms: SimTerms | None = None) -> LinearEffects:
    """The settings' linear effects in the terms of avis.plant.augmented."""
    t = terms or sim_terms(settings)
    return LinearEffects(**t.linear, actuator_gains=tuple(t.actuator_gains.tolist()),
                         sensor_gains=tuple(t.sensor_gains.tolist()), floor_highpass_hz=settings.floor.highpass_hz)


def build_model(cfg, settings: SimSettings, terms: SimTerms | None = None) -> AugmentedModel:
    """Assemble the augmented continuous-time model for a payload and simulation settings."""
    t = terms or sim_terms(settings)
    return augmented_model(true_table(cfg, settings, t), linear_effects(settings, t))
