"""The simulated plant's continuous-time model: the seed's table plus the effects switched on.

The design model (avis.plant, eqs. 20 and 35-36 with seed-notes item 1) is augmented, in one
linear system x' = A x + B w, with everything linear the settings switch on:

* the true parameters (truth overrides, ``com_offset``: eq. 21 with the CoM term of
  avis.plant.model.mass_matrix; with a load-dependent spring law the springs sit at the true
  loads' working points, section 4.2);
* ``plate_flex``: a fourth generalised coordinate eta, the twist mode w = 4 x y / (L1 L2);
* ``actuator_gain`` (input columns), ``actuator_lag`` (4 first-order force states);
* ``sensor_gain`` (output rows), ``sensor_highpass`` (4 AC-coupling states);
* the floor: acceleration a becomes displacement d and velocity d' through a critically damped
  high-pass (no drift), so the base inputs of eq. (20) are states and a is the input.

Inputs w = [f (4 commanded forces after saturation), a (4 floor accelerations at the springs),
g (nonlinear point forces: 4 cubic spring forces, 4 friction forces)]. Nonlinear forces are
computed from the signals ``C_nl x`` (spring deflections and actuator relative velocities) by
avis.drivers.sim.plant; the delay is handled there by the exact split of the sample interval.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from avis.plant import TableParameters, build_matrices, static_state
from avis.plant.geometry import actuator_points_m, spring_points_m

from avis.drivers.sim.settings import SimSettings

from avis.plant.geometry import N_CHANNELS as N  # channels

#: Input blocks of B: commanded force, floor acceleration, nonlinear point forces.
IN_F, IN_A, IN_G = slice(0, 4), slice(4, 8), slice(8, 16)
N_INPUTS = 16


@dataclass(frozen=True)
class AugmentedModel:
    """x' = A x + B w; sensor signals y = C_y x + D_y w, b = C_b x + D_b w; their time
    integrals S_y x, S_b x; nonlinear signals C_nl x.

    Attributes
    ----------
    A, B : ndarray
        Continuous-time dynamics; B's columns are [f (4), a (4), g (8)] (see module doc).
    C_y, D_y : ndarray, shape (4, n), (4, 16)
        Plate accelerations at the actuator points as the accelerometers see them (sensor
        gain and AC coupling included, before noise) [m/s^2].
    C_b, D_b : ndarray, shape (4, n), (4, 16)
        Floor acceleration under springs 1..4 [m/s^2].
    S_y, S_b : ndarray, shape (4, n)
        Time integrals of the two sensor signals (velocities, for a rigid plate without AC
        coupling): the readings are their increments over a sample interval / T.
    C_nl : ndarray, shape (8, n)
        Spring deflections from the working point [m] (4) and actuator relative velocities
        plate - base [m/s] (4): what the nonlinear forces depend on.
    table : TableParameters
        The true rigid-body parameters.
    n_q : int
        Generalised coordinates (3, or 4 with the twist mode).
    flex_modal_mass_kg : float or None
    point_mass_kg : ndarray, shape (4,)
        Effective mass at each actuator point, 1 / (T_a M^-1 T_a^T)_ii [kg].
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

    @property
    def n_states(self) -> int:
        return self.A.shape[0]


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


def _twist_shape(points_m: np.ndarray, L1_m: float, L2_m: float) -> np.ndarray:
    """w = 4 x y / (L1 L2) at the points: +-1 at the spring corners."""
    return 4.0 * points_m[:, 0] * points_m[:, 1] / (L1_m * L2_m)


def build_model(cfg, settings: SimSettings) -> AugmentedModel:
    """Assemble the augmented continuous-time model for a payload and simulation settings."""
    p = true_table(cfg, settings)
    m = build_matrices(p)
    Ts, Ta, P = m.T_spring, m.T_actuator, m.P
    M, D, K, Fu, Fd, Fdd = m.M, m.D, m.K, m.Fu, m.Fd, m.Fdd
    k = np.diag(p.springs_N_per_m)
    ka, Da = p.actuator_stiffness_N_per_m, p.actuator_damping_Ns_per_m
    flex = settings.effect("plate_flex")
    m_eta = None
    if flex:
        e = flex[0]
        m_eta = e.modal_mass_kg if e.modal_mass_kg is not None else p.mass_kg / 9.0
        ws = _twist_shape(spring_points_m(p.L1_m, p.L2_m), p.L1_m, p.L2_m)
        wa = _twist_shape(actuator_points_m(p.L1_m, p.L2_m, p.a_m), p.L1_m, p.L2_m)
        Ts, Ta = np.column_stack([Ts, ws]), np.column_stack([Ta, wa])
        # Eqs. (13)-(19) with the twist coordinate added: the same point sums, one more column.
        K = Ts.T @ k @ Ts + ka * Ta.T @ Ta
        D = Da * Ta.T @ Ta
        w = 2 * np.pi * e.frequency_hz
        # The plate's own stiffness and damping make the supported twist mode sit at
        # frequency_hz with damping_ratio (springs and actuators included).
        if K[3, 3] > w**2 * m_eta:
            raise ValueError(f"plate_flex.frequency_hz = {e.frequency_hz} Hz is below the twist frequency the "
                             f"springs alone give ({np.sqrt(K[3, 3] / m_eta) / 2 / np.pi:.1f} Hz)")
        K[3, 3] = w**2 * m_eta
        D[3, 3] = max(D[3, 3], 2 * e.damping_ratio * w * m_eta)
        M = scipy.linalg.block_diag(M, m_eta)
        Fu, Fd, Fdd = Ta.T.copy(), Ts.T @ k + ka * Ta.T @ P, Da * Ta.T @ P
    nq = M.shape[0]
    Minv = np.linalg.inv(M)

    # State layout: q, q', d, d', [lag forces], [high-pass states].
    lag = settings.effect("actuator_lag")
    hp = settings.effect("sensor_highpass")
    iq, iv, i_d, idd = 0, nq, 2 * nq, 2 * nq + N
    n = 2 * nq + 2 * N
    ilag = n
    n += N if lag else 0
    ihp = n
    n += 2 * N if hp else 0  # h and its integral

    A = np.zeros((n, n))
    B = np.zeros((n, N_INPUTS))
    gains = np.ones(N)
    for e in settings.effect("actuator_gain"):
        gains[e.channel - 1] = e.gain
    G = np.diag(gains)

    # Plate: q'' = M^-1 (-K q - D q' + Fu f + Fd d + Fdd d' + Ts^T g_spring + Ta^T g_friction).
    qdd_x = np.zeros((nq, n))
    qdd_x[:, iq:iq + nq] = -Minv @ K
    qdd_x[:, iv:iv + nq] = -Minv @ D
    qdd_x[:, i_d:i_d + N] = Minv @ Fd
    qdd_x[:, idd:idd + N] = Minv @ Fdd
    qdd_w = np.zeros((nq, N_INPUTS))
    qdd_w[:, IN_G] = Minv @ np.hstack([Ts.T, Ta.T])
    if lag:
        wc = 2 * np.pi * lag[0].corner_hz
        qdd_x[:, ilag:ilag + N] = Minv @ Fu
        A[ilag:ilag + N, ilag:ilag + N] = -wc * np.eye(N)
        B[ilag:ilag + N, IN_F] = wc * G
    else:
        qdd_w[:, IN_F] = Minv @ Fu @ G
    A[iq:iq + nq, iv:iv + nq] = np.eye(nq)
    A[iv:iv + nq] = qdd_x
    B[iv:iv + nq] = qdd_w

    # Floor: d'' = a - 2 w_l d' - w_l^2 d, a critically damped high-pass far below the modes.
    wl = 2 * np.pi * settings.floor.highpass_hz
    A[i_d:i_d + N, idd:idd + N] = np.eye(N)
    A[idd:idd + N, i_d:i_d + N] = -wl**2 * np.eye(N)
    A[idd:idd + N, idd:idd + N] = -2 * wl * np.eye(N)
    B[idd:idd + N, IN_A] = np.eye(N)
    C_b, D_b = A[idd:idd + N].copy(), B[idd:idd + N].copy()

    # Sensors: collocated accelerations (section 6.2.2) T_a q'', scaled by the sensor gains.
    sg = np.ones(N)
    for e in settings.effect("sensor_gain"):
        sg[e.channel - 1] = e.gain
    C_true, D_true = np.diag(sg) @ Ta @ qdd_x, np.diag(sg) @ Ta @ qdd_w
    # Integral of the true sensor signal: sg Ta q' (the plate velocity at the sensors).
    S_y = np.zeros((N, n))
    S_y[:, iv:iv + nq] = np.diag(sg) @ Ta
    if hp:
        # AC coupling s / (s + w_c) = 1 - w_c / (s + w_c): h' = -w_c h + y, signal y - w_c h,
        # whose integral is sg Ta q' - w_c J with J' = h.
        wc = 2 * np.pi * hp[0].corner_hz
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
                          flex_modal_mass_kg=m_eta, point_mass_kg=point_mass)


def discretize(A: np.ndarray, B: np.ndarray, h_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretisation over one step h for inputs that are held or ramp linearly.

    For w(t) = w0 + (t / h)(w1 - w0) on [0, h]: x(h) = Phi x0 + Gamma0 w0 + Gamma1 (w1 - w0),
    all three from one matrix exponential of [[A h, B h, 0], [0, 0, I], [0, 0, 0]]. Gamma0 is
    the ZOH input matrix (scipy.signal.cont2discrete 'zoh'); Gamma1 adds the first-order-hold
    ramp, used for the floor (a smooth signal) and the nonlinear forces.
    """
    n, m = A.shape[0], B.shape[1]
    big = np.zeros((n + 2 * m, n + 2 * m))
    big[:n, :n] = A * h_s
    big[:n, n:n + m] = B * h_s
    big[n:n + m, n + m:] = np.eye(m)
    E = scipy.linalg.expm(big)
    return E[:n, :n], E[:n, n:n + m], E[:n, n + m:]
