"""The seed's table augmented with the linear left-out physics: one continuous model for all.

The design model (eqs. 20 and 35-36 with seed-notes item 1) is augmented, in one linear system
x' = A x + B w, with everything linear of the catalogue (avis.plant.effects):

* ``plate_flex``: a fourth generalised coordinate eta, the twist mode w = 4 x y / (L1 L2) (+-1
  at the spring corners, the twist pattern at the sensors), acted on by springs and actuators
  through the same point sums as eqs. (13)-(19); the plate's own stiffness and damping put the
  supported twist mode at ``frequency_hz`` with ``damping_ratio``;
* ``actuator_gain`` (input columns), ``actuator_lag`` (4 first-order force states);
* ``sensor_gain`` (output rows), ``sensor_highpass`` (4 AC-coupling states and their integrals);
* the floor: acceleration a becomes displacement d and velocity d' through a critically damped
  high-pass (no drift), so the base inputs of eq. (20) are states and a is the input.

Inputs w = [f (4 commanded forces), a (4 floor accelerations at the springs), g (nonlinear
point forces: 4 spring forces, 4 actuator forces)]. The simulator (avis.drivers.sim) integrates
this model in the time domain; the diagnosis evaluates its force path (:func:`force_path`)
through :func:`avis.plant.sampled.sampled_frf`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from avis.plant.geometry import N_CHANNELS as N, actuator_points_m, spring_points_m
from avis.plant.model import build_matrices
from avis.plant.parameters import TableParameters

#: Input blocks of B: commanded force, floor acceleration, nonlinear point forces.
IN_F, IN_A, IN_G = slice(0, 4), slice(4, 8), slice(8, 16)
N_INPUTS = 16


@dataclass(frozen=True)
class LinearEffects:
    """The linear left-out physics in physical terms (None / ones: left out).

    Attributes
    ----------
    flex_frequency_hz, flex_damping_ratio : float or None
        Supported twist mode (``plate_flex``).
    flex_modal_mass_kg : float or None
        Its modal mass for the shape +-1 at the spring corners (default m / 9, a uniform plate).
    flex_inv_modal_mass_per_kg : float or None
        Alternatively its inverse (0: the mode is there but nothing couples into it, the
        effect's null; used by fits that start from "no flex").
    actuator_gains, sensor_gains : tuple of 4 float
    lag_corner_hz : float or None
        First-order actuator lag.
    highpass_corner_hz : float or None
        First-order sensor AC coupling.
    floor_highpass_hz : float
        Corner of the floor's drift-free high-pass (far below the modes).
    actuator_damping_Ns_per_m : tuple of 4 float or None
        Per-actuator damping instead of the table's one Da (an equivalent linearisation).
    """

    flex_frequency_hz: float | None = None
    flex_damping_ratio: float = 0.0
    flex_modal_mass_kg: float | None = None
    flex_inv_modal_mass_per_kg: float | None = None
    actuator_gains: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    sensor_gains: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    lag_corner_hz: float | None = None
    highpass_corner_hz: float | None = None
    floor_highpass_hz: float = 0.05
    actuator_damping_Ns_per_m: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class AugmentedModel:
    """x' = A x + B w; sensor signals y = C_y x + D_y w, b = C_b x + D_b w; their time
    integrals S_y x, S_b x; nonlinear signals C_nl x.

    Attributes
    ----------
    A, B : ndarray
        Continuous-time dynamics; B's columns are [f (4), a (4), g (8)] (module docstring).
    C_y, D_y : ndarray, shape (4, n), (4, 16)
        Plate accelerations at the actuator points as the accelerometers see them (sensor
        gain and AC coupling included, before noise) [m/s^2].
    C_b, D_b : ndarray, shape (4, n), (4, 16)
        Floor acceleration under springs 1..4 [m/s^2].
    S_y, S_b : ndarray, shape (4, n)
        Time integrals of the two sensor signals: an integrating reading is their increment
        over a sample interval / T.
    C_nl : ndarray, shape (8, n)
        Spring deflections from the working point [m] (4) and actuator relative velocities
        plate - base [m/s] (4): what the nonlinear forces depend on.
    table : TableParameters
        The rigid-body parameters.
    n_q : int
        Generalised coordinates (3, or 4 with the twist mode).
    flex_modal_mass_kg : float or None
    point_mass_kg : ndarray, shape (4,)
        Effective mass at each actuator point, 1 / (T_a M^-1 T_a^T)_ii [kg].
    floor_states : slice
        The floor states d, d' (not reachable from the forces).
    integral_states : slice
        The high-pass integrals (only the integrating readings need them).
    """

    A: np.ndarray
    B: np.ndarray
    C_y: np.ndarray
    D_y: np.ndarray
    C_b: np.ndarray
    D_b: np.ndarray
    S_y: np.ndarray
    S_b: np.ndarray
    C_nl: np.ndarray
    table: TableParameters
    n_q: int
    flex_modal_mass_kg: float | None
    point_mass_kg: np.ndarray
    floor_states: slice = field(default_factory=lambda: slice(0, 0))
    integral_states: slice = field(default_factory=lambda: slice(0, 0))

    @property
    def n_states(self) -> int:
        return self.A.shape[0]


def twist_shape(points_m: np.ndarray, L1_m: float, L2_m: float) -> np.ndarray:
    """w = 4 x y / (L1 L2) at the points: +-1 at the spring corners."""
    return 4.0 * points_m[:, 0] * points_m[:, 1] / (L1_m * L2_m)


def augmented_model(p: TableParameters, fx: LinearEffects = LinearEffects()) -> AugmentedModel:
    """Assemble the augmented continuous-time model of a table and its linear effects.

    Raises
    ------
    ValueError
        A twist-mode frequency below what the springs alone give.
    """
    m = build_matrices(p)
    Ts, Ta, P = m.T_spring, m.T_actuator, m.P
    M, D, K, Fu, Fd, Fdd = m.M, m.D, m.K, m.Fu, m.Fd, m.Fdd
    k = np.diag(p.springs_N_per_m)
    ka, Da = p.actuator_stiffness_N_per_m, p.actuator_damping_Ns_per_m
    c = None
    if fx.actuator_damping_Ns_per_m is not None:
        c = np.diag(np.asarray(fx.actuator_damping_Ns_per_m, dtype=float))
        D, Fdd = Ta.T @ c @ Ta, Ta.T @ c @ P
    m_eta = None
    Minv = None
    if fx.flex_frequency_hz is not None:
        ws = twist_shape(spring_points_m(p.L1_m, p.L2_m), p.L1_m, p.L2_m)
        wa = twist_shape(actuator_points_m(p.L1_m, p.L2_m, p.a_m), p.L1_m, p.L2_m)
        Ts, Ta = np.column_stack([Ts, ws]), np.column_stack([Ta, wa])
        # Eqs. (13)-(19) with the twist coordinate added: the same point sums, one more column.
        K = Ts.T @ k @ Ts + ka * Ta.T @ Ta
        D = Da * Ta.T @ Ta if c is None else Ta.T @ c @ Ta
        w = 2 * np.pi * fx.flex_frequency_hz
        Fu, Fd = Ta.T.copy(), Ts.T @ k + ka * Ta.T @ P
        Fdd = Da * Ta.T @ P if c is None else Ta.T @ c @ P
        if fx.flex_inv_modal_mass_per_kg is None:
            m_eta = fx.flex_modal_mass_kg if fx.flex_modal_mass_kg is not None else p.mass_kg / 9.0
            # The plate's own stiffness and damping make the supported twist mode sit at
            # frequency_hz with damping_ratio (springs and actuators included).
            if K[3, 3] > w**2 * m_eta:
                raise ValueError(f"plate_flex.frequency_hz = {fx.flex_frequency_hz} Hz is below the twist frequency "
                                 f"the springs alone give ({np.sqrt(K[3, 3] / m_eta) / 2 / np.pi:.1f} Hz)")
            K[3, 3] = w**2 * m_eta
            D[3, 3] = max(D[3, 3], 2 * fx.flex_damping_ratio * w * m_eta)
            M = scipy.linalg.block_diag(M, m_eta)
        else:
            # The same with 1 / m_eta = a given, finite at a = 0: eta's rows of M^-1 K and
            # M^-1 D are a K[3, :] and a D[3, :], with the diagonal set to w^2 and
            # max(a D33, 2 zeta w) as above.
            a = float(fx.flex_inv_modal_mass_per_kg)
            m_eta = 1.0 / a if a > 0 else None
            Minv = scipy.linalg.block_diag(np.linalg.inv(M), a)
            MK, MD = Minv @ K, Minv @ D
            MK[3, 3] = w**2
            MD[3, 3] = max(a * D[3, 3], 2 * fx.flex_damping_ratio * w)
    nq = Ts.shape[1]
    if Minv is None:
        Minv = np.linalg.inv(M)
        MK, MD = Minv @ K, Minv @ D

    # State layout: q, q', d, d', [lag forces], [high-pass states].
    lag, hp = fx.lag_corner_hz, fx.highpass_corner_hz
    iq, iv, i_d, idd = 0, nq, 2 * nq, 2 * nq + N
    n = 2 * nq + 2 * N
    ilag = n
    n += N if lag else 0
    ihp = n
    n += 2 * N if hp else 0  # h and its integral

    A = np.zeros((n, n))
    B = np.zeros((n, N_INPUTS))
    G = np.diag(np.asarray(fx.actuator_gains, dtype=float))

    # Plate: q'' = M^-1 (-K q - D q' + Fu f + Fd d + Fdd d' + Ts^T g_spring + Ta^T g_friction).
    qdd_x = np.zeros((nq, n))
    qdd_x[:, iq:iq + nq] = -MK
    qdd_x[:, iv:iv + nq] = -MD
    qdd_x[:, i_d:i_d + N] = Minv @ Fd
    qdd_x[:, idd:idd + N] = Minv @ Fdd
    qdd_w = np.zeros((nq, N_INPUTS))
    qdd_w[:, IN_G] = Minv @ np.hstack([Ts.T, Ta.T])
    if lag:
        wc = 2 * np.pi * lag
        qdd_x[:, ilag:ilag + N] = Minv @ Fu
        A[ilag:ilag + N, ilag:ilag + N] = -wc * np.eye(N)
        B[ilag:ilag + N, IN_F] = wc * G
    else:
        qdd_w[:, IN_F] = Minv @ Fu @ G
    A[iq:iq + nq, iv:iv + nq] = np.eye(nq)
    A[iv:iv + nq] = qdd_x
    B[iv:iv + nq] = qdd_w

    # Floor: d'' = a - 2 w_l d' - w_l^2 d, a critically damped high-pass far below the modes.
    wl = 2 * np.pi * fx.floor_highpass_hz
    A[i_d:i_d + N, idd:idd + N] = np.eye(N)
    A[idd:idd + N, i_d:i_d + N] = -wl**2 * np.eye(N)
    A[idd:idd + N, idd:idd + N] = -2 * wl * np.eye(N)
    B[idd:idd + N, IN_A] = np.eye(N)
    C_b, D_b = A[idd:idd + N].copy(), B[idd:idd + N].copy()

    # Sensors: collocated accelerations (section 6.2.2) T_a q'', scaled by the sensor gains.
    sg = np.asarray(fx.sensor_gains, dtype=float)
    C_true, D_true = np.diag(sg) @ Ta @ qdd_x, np.diag(sg) @ Ta @ qdd_w
    # Integral of the true sensor signal: sg Ta q' (the plate velocity at the sensors).
    S_y = np.zeros((N, n))
    S_y[:, iv:iv + nq] = np.diag(sg) @ Ta
    if hp:
        # AC coupling s / (s + w_c) = 1 - w_c / (s + w_c): h' = -w_c h + y, signal y - w_c h,
        # whose integral is sg Ta q' - w_c J with J' = h.
        wc = 2 * np.pi * hp
        A[ihp:ihp + N] = C_true
        A[ihp:ihp + N, ihp:ihp + N] -= wc * np.eye(N)
        B[ihp:ihp + N] = D_true
        A[ihp + N:ihp + 2 * N, ihp:ihp + N] = np.eye(N)
        C_y, D_y = C_true.copy(), D_true.copy()
        C_y[:, ihp:ihp + N] -= wc * np.eye(N)
        S_y[:, ihp + N:ihp + 2 * N] = -wc * np.eye(N)
    else:
        C_y, D_y = C_true, D_true
    S_b = np.zeros((N, n))
    S_b[:, idd:idd + N] = np.eye(N)  # integral of the floor acceleration: its velocity

    # Nonlinear signals: spring deflection Ts q - d, actuator relative velocity Ta q' - P d'.
    C_nl = np.zeros((2 * N, n))
    C_nl[:N, iq:iq + nq] = Ts
    C_nl[:N, i_d:i_d + N] = -np.eye(N)
    C_nl[N:, iv:iv + nq] = Ta
    C_nl[N:, idd:idd + N] = -P
    point_mass = 1.0 / np.diag(Ta @ Minv @ Ta.T)
    return AugmentedModel(A=A, B=B, C_y=C_y, D_y=D_y, C_b=C_b, D_b=D_b, S_y=S_y, S_b=S_b, C_nl=C_nl, table=p, n_q=nq,
                          flex_modal_mass_kg=m_eta, point_mass_kg=point_mass, floor_states=slice(i_d, idd + N),
                          integral_states=slice(ihp + N, ihp + 2 * N) if hp else slice(n, n))


def force_path(model: AugmentedModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C, D) from the four force commands to the four plate readings.

    The floor states are not reachable from the forces and the high-pass integrals are not
    seen by the acceleration readings: both are dropped, which leaves the transfer unchanged.
    """
    keep = np.ones(model.n_states, dtype=bool)
    keep[model.floor_states] = False
    keep[model.integral_states] = False
    idx = np.flatnonzero(keep)
    return (model.A[np.ix_(idx, idx)], model.B[idx, IN_F], model.C_y[:, idx], model.D_y[:, IN_F])
