"""H-infinity synthesis of a MIMO isolation controller on the 3-DOF plant (SLICOT via slycot).

The generalized plant is the LQG's (avis.controllers.state_feedback.floor_augmented): the table
(seed eqs. 35-36) plus the floor's heave and tilts driven by white floor acceleration through a
critically damped corner, so that the spring forces the floor causes (eq. 20's Fd, Fdd) are not
read as table motion. It is written in the three modal coordinates (heave, roll, pitch): the
four collocated readings are fitted by the rigid plate (T_actuator^+), the controller commands a
modal acceleration a_c and the actuators apply f = Fu^+ M a_c (the minimum-norm forces; the
fourth, twist direction is neither sensed nor driven, as loop shaping's twist filter does). The
runtime's one-sample computation delay plus the hold (1.5 samples of delay in all) and
``extra_delay_s`` are a first-order Pade approximant on each modal input, and the plant is the
payload with mass and inertias scaled by ``design_mass_factor`` (robustness: HinfSpec).

    exogenous w : floor acceleration (3, scaled by ``floor_accel_noise_m_per_s2``), force noise on
                  the actuators (3, ``force_noise_N``), sensor noise (3, ``sensor_noise``)
    performance z : table absolute displacement / displacement_scale, absolute velocity /
                  velocity_scale (the skyhook objective), forces / force_scale
    measurement y : the modal accelerations, control u : the modal acceleration command

The weights are Bryson scales as the LQG's (isolation goals: absolute velocity for the
transmissibility from the floor, forces and sensor noise for the force budgets); the H-infinity
criterion bounds the worst case over the floor's spectrum instead of its average. SB10AD (what
``control.hinfsyn`` calls) is run with a starting gamma found by decades (hinfsyn starts at
1e100 and its bisection then takes 10-20 s here; from a feasible decade it takes ~0.1-2 s), the
gamma used is ``gamma_backoff`` times the optimum (the optimal controller's poles run off to
infinity), the 4 x 4 controller is reduced with ``control.balred`` and discretized with Tustin.
"""
from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np

from avis.plant import TableParameters, build_matrices

from avis.controllers.disk_margins import slycot_available
from avis.controllers.registry import DesignError
from avis.controllers.state_feedback import floor_augmented

#: The extra that installs slycot (pyproject.toml).
EXTRA = "robust"


@dataclass(frozen=True)
class HinfSpec:
    """Weights of the H-infinity design (units in the names; see the module docstring).

    ``design_mass_factor`` and ``extra_delay_s`` say which plant of the uncertainty set the
    synthesis is run on: the light payload (mass and inertias x0.3, where the loop gain is 3.3x
    the nominal) with the set's extra transport delay on top of the loop's 1.5 samples. That corner
    is the one the nominal designs lose (docs/controllers.md); a controller made for it keeps the
    nominal, heavier plant at a lower crossover, with the margins to spare.
    """

    floor_corner_hz: float = 19.8
    floor_accel_noise_m_per_s2: float = 3.9e-3
    force_noise_N: float = 5.0e-3
    sensor_noise_m_per_s2: float = 3.0e-4
    displacement_scale_m: float = 0.55
    velocity_scale_m_per_s: float = 3.2e-6
    force_scale_N: float = 1.0
    gamma_backoff: float = 1.3
    reduced_order: int = 12
    design_mass_factor: float = 0.3
    extra_delay_s: float = 1.5e-3


@dataclass(frozen=True)
class HinfDesign:
    """A synthesised, reduced and discretized H-infinity controller (fused, for the step object).

    Attributes
    ----------
    A, B, C, D : ndarray
        Discrete controller, accelerations [m/s^2] -> forces [N], shapes (n, n), (n, 4), (4, n), (4, 4).
    B_w : ndarray
        Anti-windup gain (zero: the controller has no copy of the applied force).
    gamma_opt, gamma : float
        The optimal H-infinity norm found and the one the controller was made for.
    full_order, order : int
        States of the synthesised and of the reduced controller.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    B_w: np.ndarray
    gamma_opt: float
    gamma: float
    full_order: int
    order: int
    notes: tuple[str, ...] = field(default=())

    def report(self) -> dict[str, Any]:
        """What the design report says of it (gammas, orders)."""
        return {"design": {"gamma_opt": self.gamma_opt, "gamma": self.gamma, "full_order": self.full_order,
                           "order": self.order}}


def require_slycot(key: str = "controllers.hinf") -> None:
    """Raise a :class:`DesignError` naming the extra when slycot is missing."""
    if not slycot_available():
        raise DesignError(f"the H-infinity design needs slycot (SLICOT), which is not installed: "
                          f"pip install 'avis[{EXTRA}]'", key)


def modal_maps(p: TableParameters, sensor_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Tu, Ty): modal acceleration command -> 4 forces [N] and the used readings -> modal accelerations.

    Tu = Fu^+ M (minimum-norm forces for a generalized acceleration); Ty = T_actuator^+ over the
    used sensors (zero columns for a lost one), the rigid-plate fit of the readings.
    """
    m = build_matrices(p)
    used = np.asarray(sensor_mask, dtype=bool)
    Ty = np.zeros((3, 4))
    Ty[:, used] = np.linalg.pinv(m.T_actuator[used])
    return np.linalg.pinv(m.Fu) @ m.M, Ty


def generalized_plant(p: TableParameters, spec: HinfSpec, rate_hz: float, Tu: np.ndarray,
                      Ty: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C, D) of the module docstring's plant: inputs [w (9); u (3)], outputs [z (9); y (3)].

    Inputs and outputs are normalized (z by the velocity scale, w by the sensor noise) so that
    SB10AD's Riccati equations are well scaled; gamma is relative to that normalization.
    """
    T = 1.0 / rate_hz
    Ac, Bu, Gf, Ca, Du = floor_augmented(p, spec.floor_corner_hz)
    num, den = control.pade(1.5 * T + spec.extra_delay_s, 1)   # hold + computation + extra
    pd = control.ss(control.tf(num, den))
    I3 = np.eye(3)
    Ap, Bp, Cp, Dp = (np.kron(I3, np.asarray(x, dtype=float)) for x in (pd.A, pd.B, pd.C, pd.D))
    n, npd = Ac.shape[0], Ap.shape[0]
    B3, D3, C3 = Bu @ Tu, Ty @ Du @ Tu, Ty @ Ca
    hx, hy = p.L1_m / 2, p.L2_m / 2
    a, fn, sn = spec.floor_accel_noise_m_per_s2, spec.force_noise_N, spec.sensor_noise_m_per_s2
    N = n + npd
    A = np.zeros((N, N))
    A[:n, :n], A[:n, n:], A[n:, n:] = Ac, B3 @ Cp, Ap
    B = np.zeros((N, 12))
    B[:n, 0:3] = Gf @ np.diag([a, a / hy, a / hx])
    B[:n, 3:6] = B3 * fn
    B[:n, 9:12] = B3 @ Dp
    B[n:, 9:12] = Bp
    d, v = spec.displacement_scale_m, spec.velocity_scale_m_per_s
    C = np.zeros((12, N))
    C[0:3, 0:3] = np.diag([1 / d, hy / d, hx / d])
    C[3:6, 3:6] = np.diag([1 / v, hy / v, hx / v])
    C[9:12] = np.hstack([C3, D3 @ Cp])
    D = np.zeros((12, 12))
    # Forces weighted, not the modal command: |f|^2 = a_c^T Tu^T Tu a_c.
    D[6:9, 9:12] = np.linalg.cholesky(Tu.T @ Tu).T / spec.force_scale_N
    D[9:12, 3:6] = D3 * fn
    D[9:12, 6:9] = sn * I3
    D[9:12, 9:12] = D3 @ Dp
    C[:9] *= v
    D[:9] *= v
    B[:, :9] /= sn
    D[:, :9] /= sn
    return A, B, C, D


def synthesize(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, ncon: int, nmeas: int,
               backoff: float, time_scale_rad_per_s: float) -> tuple[control.StateSpace, float, float]:
    """H-infinity controller (u = K y, positive feedback as control.hinfsyn) and (gamma_opt, gamma).

    The plant is time-scaled by ``time_scale_rad_per_s`` (states in units of 1 / that) for the
    Riccati equations' conditioning; the controller is scaled back.
    """
    from slycot import sb10ad

    w = time_scale_rad_per_s
    n, m, p_ = A.shape[0], B.shape[1], C.shape[0]
    As, Bs = A / w, B / w
    start = None
    for g in 10.0 ** np.arange(-3, 9):
        try:
            sb10ad(n, m, p_, ncon, nmeas, g, As, Bs, C, D, job=4)
        except Exception:  # noqa: BLE001 - slycot raises its own arithmetic errors for too small a gamma
            continue
        start = g
        break
    if start is None:
        raise DesignError("H-infinity synthesis found no stabilizing controller for any gamma up to 1e8",
                          "controllers.hinf")
    try:
        g_opt = float(sb10ad(n, m, p_, ncon, nmeas, start, As, Bs, C, D, job=1, gtol=1e-3)[0])
    except Exception:  # noqa: BLE001 - the bisection can fail where job 4 did not: keep the decade
        g_opt = start
    g_use = backoff * g_opt
    while True:
        try:
            out = sb10ad(n, m, p_, ncon, nmeas, g_use, As, Bs, C, D, job=4)
            break
        except Exception:  # noqa: BLE001 - near the optimum the Riccati solutions may not exist
            if g_use >= start:
                out = sb10ad(n, m, p_, ncon, nmeas, start, As, Bs, C, D, job=4)
                g_use = start
                break
            g_use = min(1.5 * g_use, start)
    Ak, Bk, Ck, Dk = out[1:5]
    return control.ss(Ak * w, Bk * w, Ck, Dk), g_opt, g_use


def design_hinf(p: TableParameters, spec: HinfSpec, rate_hz: float, sensor_mask: np.ndarray | None = None) -> HinfDesign:
    """The H-infinity controller of ``spec`` for the table ``p`` at ``rate_hz`` [Hz].

    Raises
    ------
    DesignError
        Without slycot (naming the extra), or when no stabilizing controller exists.
    """
    require_slycot()
    mask = np.ones(4, dtype=bool) if sensor_mask is None else np.asarray(sensor_mask, dtype=bool)
    return _design_cached(p, spec, float(rate_hz), tuple(bool(x) for x in mask))


@functools.lru_cache(maxsize=32)
def _design_cached(p: TableParameters, spec: HinfSpec, rate_hz: float, used: tuple[bool, ...]) -> HinfDesign:
    """:func:`design_hinf` for hashable arguments: a payload is designed once per process (the
    synthesis takes ~0.3-2 s; the runtime, ``avis design`` and the tests ask for the same plants)."""
    mask = np.array(used, dtype=bool)
    f = spec.design_mass_factor
    q = p.with_(mass_kg=p.mass_kg * f, inertia_xx_kgm2=p.inertia_xx_kgm2 * f, inertia_yy_kgm2=p.inertia_yy_kgm2 * f)
    Tu, Ty = modal_maps(q, mask)
    A, B, C, D = generalized_plant(q, spec, rate_hz, Tu, Ty)
    K, g_opt, g_use = synthesize(A, B, C, D, 3, 3, spec.gamma_backoff, 2 * np.pi * 10.0)
    K4 = control.ss([], [], [], Tu) * K * control.ss([], [], [], Ty)
    full = K4.nstates
    notes: tuple[str, ...] = ()
    if 0 < spec.reduced_order < full:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                K4 = control.balred(K4, spec.reduced_order, method="truncate")
        except (ValueError, control.ControlArgument) as exc:
            notes = (f"not reduced ({exc}); {full} states kept",)
    Kd = control.c2d(K4, 1.0 / rate_hz, method="tustin")
    Ad, Bd, Cd, Dd = (np.asarray(x, dtype=float) for x in (Kd.A, Kd.B, Kd.C, Kd.D))
    Bd[:, ~mask] = 0.0
    Dd[:, ~mask] = 0.0
    for M in (Ad, Bd, Cd, Dd):
        M.setflags(write=False)   # shared by the cache
    return HinfDesign(Ad, Bd, Cd, Dd, np.zeros((Ad.shape[0], 4)), g_opt, g_use, full, Ad.shape[0], notes)
