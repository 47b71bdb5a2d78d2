"""Where the springs, actuators and sensors sit on the plate (seed eqs. 1-12).

Generalised coordinates q = [z_c, phi_x, phi_y] (heave at the plate centroid and the two tilts).
A point at (x, y) in the seed frame (x along L1, y along L2, origin at the centroid) moves
vertically by z = z_c + y phi_x + x phi_y; eqs. (5)-(8) fix the signs: spring 1 sits at
(+L1/2, -L2/2), 2 at (-L1/2, -L2/2), 3 at (-L1/2, +L2/2), 4 at (+L1/2, +L2/2). The actuators
sit on the x edges, a in from springs 1, 2, 3, 4 (eqs. 9-12).

Every matrix of the model is built from these points, so a change of L1, L2 or a changes
M, D, K, Fu, Fd and Fdd consistently.
"""
from __future__ import annotations

import numpy as np

#: Number of springs, actuators and collocated sensors (seed section 2: one of each at every
#: corner of the plate); every per-channel array in the package has this length.
N_CHANNELS = 4

#: Twist pattern over the four corners (+,-,+,-): the motion a rigid plate cannot make
#: because constraint (4), z1 + z3 = z4 + z2, forbids it (seed-notes item 5).
TWIST_PATTERN = np.array([1.0, -1.0, 1.0, -1.0])


def spring_points_m(L1_m: float, L2_m: float) -> np.ndarray:
    """(x, y) of springs 1..4 [m], shape (4, 2), from eqs. (5)-(8).

    Parameters
    ----------
    L1_m : float
        Spring spacing along x, L1 [m] (seed: 0.348).
    L2_m : float
        Spring spacing along y, L2 [m] (seed: 0.300).

    Returns
    -------
    points : (4, 2) array [m]
        Row i is (x, y) of spring i + 1 in the seed frame, origin at the plate centroid.
    """
    hx, hy = L1_m / 2.0, L2_m / 2.0
    return np.array([[hx, -hy], [-hx, -hy], [-hx, hy], [hx, hy]])


def interpolation_matrix(L1_m: float, a_m: float) -> np.ndarray:
    """P with z* = P z: actuator-point motion from spring-point motion, eqs. (9)-(12).

    The same matrix maps base motion d to d* (the seed's 'identical set of relations').

    Parameters
    ----------
    L1_m : float
        Spring spacing along x, L1 [m].
    a_m : float
        Distance of each actuator from its spring along x, a [m].

    Returns
    -------
    P : (4, 4) array [-]
        Interpolation weights 1 - a/L1 and a/L1; each row sums to one.
    """
    r = a_m / L1_m
    return np.array(
        [
            [1 - r, r, 0.0, 0.0],  # (9)  actuator 1 between springs 1 and 2
            [r, 1 - r, 0.0, 0.0],  # (10) actuator 2 between springs 1 and 2
            [0.0, 0.0, 1 - r, r],  # (11) actuator 3 between springs 3 and 4
            [0.0, 0.0, r, 1 - r],  # (12) actuator 4 between springs 4 and 3
        ]
    )


def actuator_points_m(L1_m: float, L2_m: float, a_m: float) -> np.ndarray:
    """(x, y) of actuators 1..4 [m], shape (4, 2): eqs. (9)-(12) applied to the spring points.

    Parameters
    ----------
    L1_m : float
        Spring spacing along x, L1 [m].
    L2_m : float
        Spring spacing along y, L2 [m].
    a_m : float
        Distance of each actuator from its spring along x, a [m].

    Returns
    -------
    points : (4, 2) array [m]
        Row i is (x, y) of actuator i + 1 in the seed frame.
    """
    return interpolation_matrix(L1_m, a_m) @ spring_points_m(L1_m, L2_m)


def point_map(points_m: np.ndarray) -> np.ndarray:
    """T with z_points = T q for q = [z_c, phi_x, phi_y]; rows [1, y, x], shape (n, 3).

    Its transpose maps point forces to generalised forces [F, M_x, M_y] (eq. 19).

    Parameters
    ----------
    points_m : (n, 2) array [m]
        (x, y) of the points in the seed frame, origin at the plate centroid.

    Returns
    -------
    T : (n, 3) array
        Vertical point motion [m] per generalised coordinate: 1 [-] for z_c, y and x [m/rad]
        for phi_x and phi_y (small angles, eqs. 5-8).
    """
    points_m = np.asarray(points_m, dtype=float)
    return np.column_stack([np.ones(len(points_m)), points_m[:, 1], points_m[:, 0]])


def sensor_to_generalized(points_m: np.ndarray) -> np.ndarray:
    """Least-squares map from four point readings to [z_c, phi_x, phi_y], shape (3, 4).

    Four collocated sensors over-determine three rigid-body coordinates (seed-notes item 5);
    this is the pseudo-inverse of :func:`point_map`.

    Parameters
    ----------
    points_m : (4, 2) array [m]
        (x, y) of the four sensors in the seed frame.

    Returns
    -------
    S : (3, 4) array
        q = S y: [z_c, phi_x, phi_y] from the four readings; [-] in the z_c row (1/4 each on
        the seed's layout, eq. 1), [1/m] in the tilt rows (eqs. 2-3 on the seed's layout).
    """
    return np.linalg.pinv(point_map(points_m))


def twist_residual_vector(points_m: np.ndarray) -> np.ndarray:
    """Unit vector w, shape (4,), spanning the readings no rigid motion produces.

    ``w @ y`` is the residual of the least-squares fit of y by rigid-body motion. For the
    symmetric layout of the seed it is proportional to the twist pattern (+,-,+,-).

    Parameters
    ----------
    points_m : (4, 2) array [m]
        (x, y) of the four sensors in the seed frame; not collinear.

    Returns
    -------
    w : (4,) array [-]
        Unit vector of the left null space of :func:`point_map`, oriented so that
        ``w @ TWIST_PATTERN >= 0``.
    """
    T = point_map(points_m)
    # The left null space of T (4x3) is one-dimensional for four non-collinear points.
    u, _, _ = np.linalg.svd(T, full_matrices=True)
    w = u[:, 3]
    # Orient it like the twist pattern so its sign means the same thing on every layout.
    return w if w @ TWIST_PATTERN >= 0 else -w


def rigid_fit(readings: np.ndarray, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fit rigid-body motion to four readings.

    Parameters
    ----------
    readings : (4,) or (n, 4) array [any unit]
        Point readings (displacement, velocity or acceleration); the outputs carry their unit.
    points_m : (4, 2) array [m]
        Where the readings were taken, (x, y) in the seed frame.

    Returns
    -------
    q : ndarray, shape (3,) or (n, 3)
        Generalised coordinates [z_c, phi_x, phi_y] in the readings' unit (per m for tilts).
    twist : ndarray, shape () or (n,)
        Residual along :func:`twist_residual_vector`, in the readings' unit.
    """
    readings = np.asarray(readings, dtype=float)
    q = readings @ sensor_to_generalized(points_m).T
    twist = readings @ twist_residual_vector(points_m)
    return q, twist
