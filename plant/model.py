"""Equations of motion of the table, M q'' + D q' + K q = Fu u + Fd d + Fdd d' (seed eq. 20).

All matrices are assembled from the spring and actuator points of :mod:`avis.plant.geometry`
(eqs. 13-19), not typed in, so they equal eqs. (21)-(26) for the seed's symmetric layout and
stay right for any other geometry or a centre of mass off the centroid.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avis.plant.geometry import actuator_points_m, interpolation_matrix, point_map, spring_points_m
from avis.plant.parameters import TableParameters


@dataclass(frozen=True)
class TableMatrices:
    """The matrices of eq. (20) plus the point maps they were built from.

    Attributes
    ----------
    M, D, K : ndarray, shape (3, 3)
        Mass [kg, kg m^2], damping [N s/m ...] and stiffness [N/m ...] matrices.
    Fu : ndarray, shape (3, 4)
        Actuator force to generalised force (eq. 24).
    Fd, Fdd : ndarray, shape (3, 4)
        Base displacement / base velocity at the springs to generalised force (eqs. 25-26,
        corrected reading of seed-notes item 2).
    T_spring, T_actuator : ndarray, shape (4, 3)
        Generalised coordinates to vertical motion at the spring / actuator points.
    P : ndarray, shape (4, 4)
        Spring-point to actuator-point interpolation (eqs. 9-12).
    """

    M: np.ndarray
    D: np.ndarray
    K: np.ndarray
    Fu: np.ndarray
    Fd: np.ndarray
    Fdd: np.ndarray
    T_spring: np.ndarray
    T_actuator: np.ndarray
    P: np.ndarray


def mass_matrix(p: TableParameters) -> np.ndarray:
    """Mass matrix about the centroid coordinates (eq. 21 when the CoM is at the centroid).

    The CoM moves by t . q with t = [1, y_c, x_c]; the kinetic energy
    1/2 m (t . q')^2 + 1/2 (Jxx phi_x'^2 + Jyy phi_y'^2) gives M = m t t^T + diag(0, Jxx, Jyy).

    Parameters
    ----------
    p : TableParameters
        Mass, inertias about the centre of mass and its offset from the centroid.

    Returns
    -------
    M : (3, 3) array
        Mass matrix for q = [z_c, phi_x, phi_y]: [kg] on the heave diagonal, [kg m^2] on the
        tilt diagonal, [kg m] in the heave-tilt coupling.
    """
    t = np.array([1.0, p.com_y_m, p.com_x_m])
    return p.mass_kg * np.outer(t, t) + np.diag([0.0, p.inertia_xx_kgm2, p.inertia_yy_kgm2])


def build_matrices(p: TableParameters) -> TableMatrices:
    """Assemble M, D, K, Fu, Fd, Fdd from the geometry (eqs. 13-26).

    Parameters
    ----------
    p : TableParameters
        Geometry, mass, inertias, spring and actuator constants.

    Returns
    -------
    TableMatrices
        The matrices of eq. (20) and the point maps they were built from.
    """
    Ts = point_map(spring_points_m(p.L1_m, p.L2_m))
    Ta = point_map(actuator_points_m(p.L1_m, p.L2_m, p.a_m))
    P = interpolation_matrix(p.L1_m, p.a_m)
    k = np.diag(p.springs_N_per_m)
    ka, Da = p.actuator_stiffness_N_per_m, p.actuator_damping_Ns_per_m
    # Springs (eq. 13) act at the spring points; actuators (eq. 14) at the actuator points,
    # whose base motion d* = P d (eqs. 9-12 applied to the lower plate).
    K = Ts.T @ k @ Ts + ka * Ta.T @ Ta
    D = Da * Ta.T @ Ta
    Fu = Ta.T.copy()
    Fd = Ts.T @ k + ka * Ta.T @ P
    Fdd = Da * Ta.T @ P
    return TableMatrices(M=mass_matrix(p), D=D, K=K, Fu=Fu, Fd=Fd, Fdd=Fdd, T_spring=Ts, T_actuator=Ta, P=P)
