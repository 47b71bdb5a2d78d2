"""Decentralized loop shaping (seed section 6.2.2): one skyhook loop per actuator/sensor pair.

Each actuator i is driven by its collocated acceleration, designed on the diagonal G_sys,ii(s)
of eq. (39) (by default the rigid-body fit of the four readings at actuator i, which on a rigid
plate is reading i itself; see :func:`sensor_reconstruction`). The shape, per channel,

    K_i(s) = -c_i * s / (s + w_l)^2 * (1 + s/w_z) / (1 + s/w_p) * w_r^2 / (s^2 + 2 zeta_r w_r s + w_r^2)

is skyhook damping (force = -c * absolute velocity): 1/(s + w_l) is the integrator that turns
acceleration into velocity, with a leak at w_l so an accelerometer offset cannot make it drift,
s/(s + w_l) a high-pass at the same corner that removes the offset itself (in steady state: at
switch-on the offset is a step to it, which at w_l = 0.02 Hz saturates the actuators, so the
runtime starts the controller in the offset's steady state, StepController.initialize with the
offset avis.runtime.offset measured while passive), and the second-order
low-pass at w_r rolls the loop off above the active band, before the sample-and-hold and the
one-sample delay eat the phase margin. The optional phase lead (zero w_z < pole w_p, unit gain
at DC, absent unless both are given) buys back, around and above the crossover, the phase that
hold, delay and roll-off take: with it the loop stays near -60 deg instead of -90 deg where
|L| ~ 1, so |1 + L| > 1 above the crossover and the table isolates better than passive there
(avis.controllers.tuning chooses it). Above the suspension modes G_sys,ii -> G_ii(inf)
= (T_a M^-1 Fu)_ii (the mass line), so the loop gain is c_i G_ii(inf) / s and the crossover is
w_c = c_i G_ii(inf): that is how ``bandwidth_hz`` sets c_i (unless ``damping_Ns_per_m`` gives
it directly).

Discretized at the loop rate with Tustin prewarped at the crossover (or ZOH), realized as
second-order sections (scipy.signal.zpk2sos), and the sections of the four channels fused into
one block-diagonal state space for the step object.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import control
import numpy as np
from scipy import signal

from avis.plant import TableParameters, build_matrices

if TYPE_CHECKING:
    from avis.controllers.designs.loop_shaping import LoopShapingSpec


@dataclass(frozen=True)
class LoopShapingDesign:
    """The designed decentralized controller.

    Attributes
    ----------
    damping_Ns_per_m : ndarray, shape (4,)
        Skyhook damping c_i of each channel [N s/m].
    crossover_hz : ndarray, shape (4,)
        Diagonal-loop crossover the gains were chosen for [Hz].
    continuous : tuple of control.TransferFunction
        K_i(s) per channel (acceleration [m/s^2] -> force [N]).
    discrete : tuple of control.TransferFunction
        K_i(z) at the loop rate.
    sos : tuple of ndarray
        Second-order sections of each K_i(z), scipy layout (n_sections, 6).
    A, B, C, D, B_w : ndarray
        Fused realization for :class:`~avis.controllers.step.StepController` (inputs already
        mapped through the sensor reconstruction for a sensor mask).
    reconstruction : ndarray, shape (4, 4)
        y_used = R y (:func:`sensor_reconstruction`): the rigid-body part of the readings at
        each actuator point (twist removed); with a lost sensor its collocated acceleration is
        rebuilt from the rigid-body fit of the other three (seed-notes item 5).
    """

    damping_Ns_per_m: np.ndarray
    crossover_hz: np.ndarray
    continuous: tuple
    discrete: tuple
    sos: tuple
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    B_w: np.ndarray
    reconstruction: np.ndarray
    method: str
    bandwidth_hz: float


def mass_line_gain(p: TableParameters) -> np.ndarray:
    """G_sys,ii(s -> inf) = diag(T_a M^-1 Fu) [m/s^2 per N], the high-frequency diagonal gain."""
    m = build_matrices(p)
    return np.diag(m.T_actuator @ np.linalg.solve(m.M, m.Fu)).copy()


def sensor_reconstruction(p: TableParameters, sensor_mask: np.ndarray, rigid: bool = True) -> np.ndarray:
    """R with y_used = R y: each channel's collocated acceleration from the rigid-body fit.

    With ``rigid`` (or a lost sensor) R = T_a pinv(T_a[used]) on the used columns: the fit of
    heave and tilts to the used readings, evaluated at every actuator point (seed-notes item 5).
    With four sensors that is the projector that removes the twist pattern (+,-,+,-), the one
    motion a rigid plate cannot make: a flexible plate's twist mode is then invisible to the
    loops and cannot be destabilized by them; on the rigid model R y = y exactly. Without
    ``rigid`` and all sensors, R = I (each actuator sees exactly its own sensor).
    """
    mask = np.asarray(sensor_mask, dtype=bool)
    if mask.all() and not rigid:
        return np.eye(4)
    if mask.sum() < 3:
        raise ValueError("at least three sensors are needed to observe heave and both tilts")
    Ta = build_matrices(p).T_actuator
    fit = np.linalg.pinv(Ta[mask])          # (3, n_used): q from the used readings
    R = np.zeros((4, 4))
    R[:, mask] = Ta @ fit
    return R


def channel_zpk(c_Ns_per_m: float, spec: LoopShapingSpec) -> tuple[np.ndarray, np.ndarray, float]:
    """Zeros, poles [rad/s] and gain of K_i(s) (module docstring) for one channel."""
    if spec.rolloff_hz is None:
        raise ValueError("rolloff_hz is unset: designs take specs resolved by check_specs")
    wl = 2 * np.pi * spec.leak_hz
    wr = 2 * np.pi * spec.rolloff_hz
    zr = spec.rolloff_damping
    lp = np.roots([1.0, 2 * zr * wr, wr**2])
    zeros, poles, gain = [0.0], [-wl, -wl, *lp], -c_Ns_per_m * wr**2
    if spec.lead_zero_hz is not None and spec.lead_pole_hz is not None:
        wz, wp = 2 * np.pi * spec.lead_zero_hz, 2 * np.pi * spec.lead_pole_hz
        zeros.append(-wz)
        poles.append(-wp)
        gain *= wp / wz                  # (1 + s/w_z)/(1 + s/w_p) = (w_p/w_z) (s + w_z)/(s + w_p)
    return np.array(zeros), np.array(poles), gain


def channel_controller(c_Ns_per_m: float, spec: LoopShapingSpec) -> control.TransferFunction:
    """K_i(s) of the module docstring for one channel (acceleration [m/s^2] -> force [N])."""
    z, p, k = channel_zpk(c_Ns_per_m, spec)
    return control.tf(control.zpk(z, p, k))


def discretize_zpk(z: np.ndarray, p: np.ndarray, k: float, rate_hz: float, method: str,
                   prewarp_hz: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Discrete zeros, poles and gain of a continuous zpk.

    ``tustin``: the bilinear map prewarped so K(z) equals K(s) exactly at ``prewarp_hz``
    (scipy.signal.bilinear_zpk with the equivalent rate w_p / (2 tan(w_p T / 2))), pole by pole,
    which stays well conditioned where a polynomial route would not (the roll-off's w_r^2 next
    to the leak's w_l). ``zoh``: scipy.signal.cont2discrete of the zpk.
    """
    if method == "tustin":
        wp = 2 * np.pi * prewarp_hz
        fs_eq = wp / (2 * np.tan(wp / (2 * rate_hz)))
        return signal.bilinear_zpk(z, p, k, fs_eq)
    num, den, _ = signal.cont2discrete(signal.zpk2tf(z, p, k), 1.0 / rate_hz, method="zoh")
    return signal.tf2zpk(np.atleast_1d(np.squeeze(num)), den)


def _sos_to_ss(sos: np.ndarray, dt: float) -> control.StateSpace:
    """Chain the second-order sections into one state space (each section minimal, 2 states)."""
    sys = None
    for sec in sos:
        b, a = sec[:3], sec[3:]
        # scipy's realization, with or without slycot (its td04ad would pick other states).
        s = control.ss(control.tf(b, a, dt), method="scipy")
        sys = s if sys is None else control.series(sys, s)
    return sys


def design_loop_shaping(p: TableParameters, spec: LoopShapingSpec, rate_hz: float,
                        sensor_mask: np.ndarray | None = None) -> LoopShapingDesign:
    """Design, discretize and realize the four skyhook loops for the plant ``p``.

    Parameters
    ----------
    p : TableParameters
    spec : LoopShapingSpec
    rate_hz : float
        Loop rate [Hz].
    sensor_mask : ndarray of bool, shape (4,), optional
        False for a lost accelerometer; its channel is fed from the rigid-body reconstruction.
    """
    dt = 1.0 / rate_hz
    mask = np.ones(4, dtype=bool) if sensor_mask is None else np.asarray(sensor_mask, dtype=bool)
    g_inf = mass_line_gain(p)
    if spec.damping_Ns_per_m is not None:
        c = np.full(4, float(spec.damping_Ns_per_m))
    else:
        c = 2 * np.pi * spec.bandwidth_hz / g_inf
    crossover = c * g_inf / (2 * np.pi)
    Ks, Kz, soss, blocks = [], [], [], []
    for i in range(4):
        K = channel_controller(float(c[i]), spec)
        z, pz, k = discretize_zpk(*channel_zpk(float(c[i]), spec), rate_hz, spec.discretization, float(crossover[i]))
        Kd = control.tf(control.zpk(z, pz, k, dt))
        sos = signal.zpk2sos(z, pz, k)
        Ks.append(K)
        Kz.append(Kd)
        soss.append(sos)
        blocks.append(_sos_to_ss(sos, dt))
    n = [b.nstates for b in blocks]
    N = sum(n)
    A, B, C, D = np.zeros((N, N)), np.zeros((N, 4)), np.zeros((4, N)), np.zeros((4, 4))
    B_w = np.zeros((N, 4))
    o = 0
    for i, b in enumerate(blocks):
        sl = slice(o, o + n[i])
        A[sl, sl], B[sl, i], C[i, sl], D[i, i] = b.A, b.B[:, 0], b.C[0, :], b.D[0, 0]
        B_w[sl, i] = _antiwindup_gain(np.asarray(b.A), np.asarray(b.C), rate_hz, float(crossover[i]))
        o += n[i]
    R = sensor_reconstruction(p, mask, spec.twist_filter)
    return LoopShapingDesign(c, crossover, tuple(Ks), tuple(Kz), tuple(soss), A, B @ R, C, D @ R, B_w, R,
                             spec.discretization, spec.bandwidth_hz)


def _antiwindup_gain(A: np.ndarray, C: np.ndarray, rate_hz: float, crossover_hz: float) -> np.ndarray:
    """Back-calculation gain l with A - l C stable and fast (observer-form anti-windup).

    While the actuator saturates, the channel runs s+ = (A - l C) s + ... + l a, i.e. it
    tracks the applied force a instead of integrating an error it cannot act on. The poles are
    placed on the real axis at two to five times the crossover, well inside the unit circle.
    """
    n = A.shape[0]
    f = crossover_hz * np.linspace(2.0, 5.0, n)
    poles = np.exp(-2 * np.pi * f / rate_hz)
    return control.place(A.T, C.T, poles).T[:, 0]
