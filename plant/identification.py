"""The seed's parameter identification from eigenfrequencies (section 4.4).

With the actuators disconnected (ka = 0, Da = 0) eq. (20) decouples: heave 4 k = w_z^2 m,
pitch L2^2 k = w_x^2 J_xx, roll L1^2 k = w_y^2 J_yy.
"""
from __future__ import annotations

import math


def _omega(f_hz: float) -> float:
    if not f_hz > 0:
        raise ValueError(f"eigenfrequency must be positive, got {f_hz} Hz")
    return 2.0 * math.pi * f_hz


def spring_stiffness_from_heave(heave_hz: float, mass_kg: float) -> float:
    """k = w_z^2 m / 4 [N/m] (section 4.4).

    The seed's own numbers (6.16 Hz, 19.274 kg) give 7218 N/m, not the printed 7282 N/m
    (seed-notes item 3).
    """
    return _omega(heave_hz) ** 2 * mass_kg / 4.0


def inertia_xx_from_pitch(pitch_hz: float, spring_stiffness_N_per_m: float, L2_m: float) -> float:
    """J_xx = L2^2 k / w_x^2 [kg m^2] (section 4.4)."""
    return L2_m**2 * spring_stiffness_N_per_m / _omega(pitch_hz) ** 2


def inertia_yy_from_roll(roll_hz: float, spring_stiffness_N_per_m: float, L1_m: float) -> float:
    """J_yy = L1^2 k / w_y^2 [kg m^2] (section 4.4)."""
    return L1_m**2 * spring_stiffness_N_per_m / _omega(roll_hz) ** 2
