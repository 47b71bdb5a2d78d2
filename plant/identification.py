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

    Parameters
    ----------
    heave_hz : float
        Measured heave eigenfrequency f_z = w_z / 2 pi with the actuators disconnected [Hz];
        must be positive.
    mass_kg : float
        Suspended mass m [kg].

    Returns
    -------
    float
        Stiffness k of one of the four springs [N/m].
    """
    return _omega(heave_hz) ** 2 * mass_kg / 4.0


def inertia_xx_from_pitch(pitch_hz: float, spring_stiffness_N_per_m: float, L2_m: float) -> float:
    """J_xx = L2^2 k / w_x^2 [kg m^2] (section 4.4).

    Parameters
    ----------
    pitch_hz : float
        Measured pitch (about x) eigenfrequency f_x = w_x / 2 pi, actuators disconnected [Hz];
        must be positive.
    spring_stiffness_N_per_m : float
        Stiffness k of one spring, e.g. from :func:`spring_stiffness_from_heave` [N/m].
    L2_m : float
        Spring spacing along y, L2 [m].

    Returns
    -------
    float
        Moment of inertia J_xx about the x axis through the centre of mass [kg m^2].
    """
    return L2_m**2 * spring_stiffness_N_per_m / _omega(pitch_hz) ** 2


def inertia_yy_from_roll(roll_hz: float, spring_stiffness_N_per_m: float, L1_m: float) -> float:
    """J_yy = L1^2 k / w_y^2 [kg m^2] (section 4.4).

    Parameters
    ----------
    roll_hz : float
        Measured roll (about y) eigenfrequency f_y = w_y / 2 pi, actuators disconnected [Hz];
        must be positive.
    spring_stiffness_N_per_m : float
        Stiffness k of one spring, e.g. from :func:`spring_stiffness_from_heave` [N/m].
    L1_m : float
        Spring spacing along x, L1 [m].

    Returns
    -------
    float
        Moment of inertia J_yy about the y axis through the centre of mass [kg m^2].
    """
    return L1_m**2 * spring_stiffness_N_per_m / _omega(roll_hz) ** 2
