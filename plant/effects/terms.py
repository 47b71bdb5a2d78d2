"""What an effect contributes to each consumer, in the consumer's own vocabulary (plain numpy).

Two consumers, two separate realisations (the independence of the time-domain simulation from
the diagnosis's frequency-domain model is what proves the diagnosis):

* :class:`SimTerms`: the time-domain simulator (avis.drivers.sim) -- true-table changes,
  fields of the augmented state space (avis.plant.augmented.LinearEffects), transport delay,
  reading offset, force clip, per-channel reading skew, and :class:`PointForce` laws that the
  sub-stepped integrator (avis.drivers.sim.nonlinear) integrates;
* :class:`FrfTerms` / :class:`LevelTerms`: the diagnosis's frequency response
  (avis.tools.diagnosis.effects.frf) -- CoM, delay, augmented-model fields, measurement chain,
  row / column factors, and per excitation level the equivalent-linearised spring stiffness,
  actuator damping and FRF gain.

Each effect's module fills them from its parameters (``simulate`` / ``fit_frf`` / ``fit_level``);
the consumers know the vocabulary, never the effect names.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

#: Rows of the augmented model's nonlinear signals C_nl x (avis.plant.augmented.AugmentedModel):
#: spring deflections from the working point [m], actuator relative velocities [m/s].
SIGNAL_ROWS: dict[str, tuple[int, ...]] = {"spring_deflection": (0, 1, 2, 3), "actuator_velocity": (4, 5, 6, 7)}


class PointForce(Protocol):
    """A nonlinear point-force law integrated by the sub-stepper (one value per signal row).

    ``forces`` and ``path_average`` are plain Python on a few floats: they run every sub-step.
    """

    #: Which signals the law reads and which point forces it returns (a key of SIGNAL_ROWS).
    signals: str

    def bind(self, h_min_s: float, point_mass_kg: np.ndarray, stiff_limit: float) -> None:
        """Constants known once the sub-steps are built (shortest sub-step [s], effective mass
        at the actuator points [kg], the |dw/ds| above which a channel is stiff)."""

    def forces(self, vals: list[float], w: list[float], dw: list[float]) -> None:
        """Append the forces [N] at the signals ``vals`` to ``w`` and their derivatives to ``dw``."""

    def path_average(self, s0: list[float], s1: list[float], w_stiff: list[float], out: list[float]) -> None:
        """Append the mean force along the straight signal path s0 -> s1 of a sub-step to ``out``
        (``w_stiff``: the implicit predictor's forces, for channels that stay stiff)."""

    def truth(self) -> dict[str, float]:
        """Entries for the recording's ``truth:`` (e.g. a resolved default)."""


@dataclass
class SimTerms:
    """What the switched-on effects ask of the time-domain simulator.

    Attributes
    ----------
    table : dict
        Changes of the true TableParameters (e.g. ``com_x_m``, ``com_y_m``) [SI].
    linear : dict
        Keyword arguments of avis.plant.augmented.LinearEffects (augmented state space).
    actuator_gains, sensor_gains : ndarray, shape (4,)
        Delivered / commanded force and reading / true acceleration per channel.
    delay_s : float
        Transport delay of the force commands [s].
    offset_samples : float
        Timing offset of all readings [samples].
    force_limit_N : float
        Clip of the delivered force [N] (inf: none beyond the amplifier's).
    skews : list of (int, float)
        Per-channel reading offsets (channel 1..4, samples).
    antialias_hz, antialias_order : float or None, int or None
        The measurement chain's anti-aliasing filter (the truth report's ``measurement``).

    The nonlinear point-force laws of the sub-stepped path come from each substepped effect's
    ``point_force`` hook instead (ordered by the registry, not by the settings).
    """

    table: dict[str, float] = field(default_factory=dict)
    linear: dict[str, Any] = field(default_factory=dict)
    actuator_gains: np.ndarray = field(default_factory=lambda: np.ones(4))
    sensor_gains: np.ndarray = field(default_factory=lambda: np.ones(4))
    delay_s: float = 0
    offset_samples: float = 0  # an int 0 as sum() starts: 0 + x is x of whatever type
    force_limit_N: float = math.inf
    skews: list[tuple[int, float]] = field(default_factory=list)
    antialias_hz: float | None = None
    antialias_order: int | None = None


@dataclass
class FrfTerms:
    """What the effects of one candidate ask of the diagnosis's frequency response.

    Attributes
    ----------
    com_x_m, com_y_m : float
        Centre of mass [m].
    delay_s : float
        Transport delay [s].
    linear : dict
        LinearEffects keyword arguments common to every level.
    chain : avis.plant.measurement.MeasurementChain
        The measurement chain (offset, anti-aliasing filter).
    skews : dict
        Row index 0..3 -> extra reading offset [samples].
    row, col : ndarray, shape (4,)
        Factors of the FRF rows (sensors) and columns (actuators).
    wa_norm2 : float
        |w_a|^2 of the twist shape at the actuator points (the twist normalisation).
    """

    com_x_m: float
    com_y_m: float
    chain: Any
    wa_norm2: float
    delay_s: float = 0.0
    linear: dict[str, Any] = field(default_factory=dict)
    skews: dict[int, float] = field(default_factory=dict)
    row: np.ndarray = field(default_factory=lambda: np.ones(4))
    col: np.ndarray = field(default_factory=lambda: np.ones(4))


@dataclass
class LevelTerms:
    """One excitation level's equivalent linearisation (statistical, Gaussian excitation).

    Attributes
    ----------
    level : int
        Index of the level.
    levels : LevelStats or None
        rms spring deflection [m], actuator velocity [m/s] and force [N] per level.
    base : mapping
        Layer-1 parameters (k, ka, Da, m, Jxx, Jyy) [SI].
    k_springs_N_per_m : ndarray, shape (4,)
        Spring stiffnesses of the level.
    actuator_damping_Ns_per_m : ndarray or None
        Per-actuator damping of the level (None: the table's Da).
    gains : list of float
        Factors of the whole FRF of the level, applied in order after it is evaluated.
    """

    level: int
    levels: Any
    base: Any
    k_springs_N_per_m: np.ndarray
    actuator_damping_Ns_per_m: np.ndarray | None = None
    gains: list[float] = field(default_factory=list)
