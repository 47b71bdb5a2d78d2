"""Centralized observer + state feedback (seed section 6.3), designed in discrete time.

Two designs share one realization:

* ``pole_placement``: the seed's observer + pole placement (6.3.3). Observer poles on a circle of radius
  ``observer_bandwidth_hz`` (all the same distance from the origin, as 6.3.2 advises), the
  controller's poles at one third of them (``controller_pole_ratio``), both mapped to the loop
  rate by z = exp(s T) (seed-notes item 7) and placed with control.place on the ZOH plant.
  Multiplicities never exceed rank B = rank C = 3.
* ``lqg``: the same structure with an LQR gain and a Kalman filter whose model includes the
  floor motion (heave and tilts of the base, driven by white floor acceleration through a
  critically damped second-order corner). Without it the observer reads floor motion as table
  motion, because the accelerometers see the spring forces the floor causes (eq. 20's Fd, Fdd).

The runtime's one-sample delay is part of both: the force the controller computes at tick k
acts during [(k+1)T, (k+2)T). The realization therefore keeps a copy w of the force currently
held (known exactly: it is the previous command, or what :meth:`StepController.applied` says
was applied) and uses a current estimator:

    x_hat = x_bar + M (y - C x_bar - D w)        measurement update with y[k]
    v     = -K1 x_hat - K2 w                      feedback for the force applied next tick
    x_bar <- Ad x_hat + Bd w,  w <- v             time update

For placement K1 = Kx Ad, K2 = Kx Bd (the state is predicted to when v acts), which gives
closed-loop poles eig(Ad - Bd Kx) U eig(Ad - L C) U {0 (x4)} with L = Ad M the predictor gain:
exactly the requested poles. For LQG, [K1, K2] is dlqr's gain of the delay-augmented plant.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import control
import numpy as np
from scipy import linalg

from avis.plant import TableParameters, build_matrices, state_space

from avis.controllers.sampled import discrete_plant
from avis.controllers.registry import DesignError

if TYPE_CHECKING:
    from avis.controllers.designs.lqg import LqgSpec
    from avis.controllers.designs.pole_placement import ObserverSpec


@dataclass(frozen=True)
class Structure:
    """Controllability and observability of the ZOH plant (eqs. 40-41) as numbers.

    Ranks use a tolerance relative to the largest singular value; the smallest singular value
    of the (column-scaled) matrix says how far from losing rank the plant is.
    """

    n_states: int
    controllability_rank: int
    controllability_min_sv: float
    observability_rank: int
    observability_min_sv: float
    rank_B: int
    rank_C: int

    @property
    def controllable(self) -> bool:
        return self.controllability_rank == self.n_states

    @property
    def observable(self) -> bool:
        return self.observability_rank == self.n_states

    def summary(self) -> dict:
        return {"n_states": self.n_states, "controllability_rank": self.controllability_rank,
                "controllability_min_sv": self.controllability_min_sv,
                "observability_rank": self.observability_rank, "observability_min_sv": self.observability_min_sv,
                "rank_B": self.rank_B, "rank_C": self.rank_C,
                "controllable": self.controllable, "observable": self.observable}


def _rank_and_min_sv(M: np.ndarray) -> tuple[int, float]:
    # Normalise each column so that the states' different units (m vs m/s) do not decide rank.
    norms = np.linalg.norm(M, axis=0)
    Mn = M / np.where(norms > 0, norms, 1.0)
    sv = np.linalg.svd(Mn, compute_uv=False)
    tol = max(Mn.shape) * np.finfo(float).eps * sv[0] * 1e3
    return int(np.sum(sv > tol)), float(sv[-1] / sv[0])


def structure(A: np.ndarray, B: np.ndarray, C: np.ndarray, dt_s: float | None = None) -> Structure:
    """Rank and conditioning of S = ctrb(A, B) (eq. 40) and P^T = obsv(A, C) (eq. 41).

    For a discrete model (``dt_s`` given) the test runs on the delta operator (A - I) / T:
    the Krylov spaces of A and A - I are the same (so are the ranks), but A = exp(A_c T) is
    so close to I at kHz rates that [B, AB, ...] is numerically rank deficient, while
    (A - I) / T ~ A_c is as well conditioned as the continuous test.
    """
    n = A.shape[0]
    Ak = (A - np.eye(n)) / dt_s if dt_s is not None else A
    rc, sc = _rank_and_min_sv(control.ctrb(Ak, B))
    ro, so = _rank_and_min_sv(control.obsv(Ak, C).T)
    return Structure(n, rc, sc, ro, so, int(np.linalg.matrix_rank(B)), int(np.linalg.matrix_rank(C)))


@dataclass(frozen=True)
class ObserverDesign:
    """An observer-based controller and everything needed to check it.

    Attributes
    ----------
    Ad, Bd, C, D : ndarray
        Model the estimator runs (plant, or plant + floor for LQG) at the loop rate.
    M : ndarray
        Current-estimator gain; L = Ad M is the predictor gain with eig(Ad - L C) the
        observer error poles.
    K1, K2 : ndarray
        Feedback gains on the estimate and on the held force.
    Kx : ndarray or None
        Pole placement only: the state feedback with eig(Ad - Bd Kx) the requested poles.
    controller_poles_z, observer_poles_z : ndarray
        The requested (placement) or resulting (LQG) discrete poles.
    A, B, C_k, D_k, B_w : ndarray
        Fused realization for the step object.
    structure : Structure
        Of the model the estimator runs at the loop rate (for LQG: table + floor, whose floor
        states no force can move, so its controllability rank is 6 of 12 by construction).
    continuous_structure : Structure
        Of the continuous table model, eqs. (40)-(41) as the seed states them.
    """

    Ad: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    D: np.ndarray
    M: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    Kx: np.ndarray | None
    controller_poles_z: np.ndarray
    observer_poles_z: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C_k: np.ndarray
    D_k: np.ndarray
    B_w: np.ndarray
    structure: Structure
    continuous_structure: Structure

    @property
    def L(self) -> np.ndarray:
        """Predictor-form observer gain, eig(Ad - L C) = observer poles."""
        return self.Ad @ self.M


    @property
    def held_force_states(self) -> slice:
        """The last four states: the observer's copy of the force the actuators hold now."""
        n = self.A.shape[0]
        return slice(n - 4, n)

    def report(self) -> dict[str, Any]:
        """What the design report says of an observer-based design (structure and poles)."""
        zc, zo = np.asarray(self.controller_poles_z), np.asarray(self.observer_poles_z)
        return {"design": {"structure": self.structure.summary(),
                           "structure_continuous": self.continuous_structure.summary(),
                           "controller_poles_z": {"re": zc.real, "im": zc.imag},
                           "observer_poles_z": {"re": zo.real, "im": zo.imag}}}


def realize(Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray, D: np.ndarray, M: np.ndarray, K1: np.ndarray,
            K2: np.ndarray, used: np.ndarray) -> tuple[np.ndarray, ...]:
    """Fused (A, B, C, D, B_w) of the current estimator + feedback of the module docstring.

    ``C``, ``D`` and ``M`` are for the used sensor channels only; the returned B and D have
    four columns with zeros for the unused channels.
    """
    n = Ad.shape[0]
    I = np.eye(n)
    P = np.hstack([Ad @ (I - M @ C), Bd - Ad @ M @ D])         # x_bar+ from [x_bar; w]
    Q = Ad @ M                                                 # x_bar+ from y
    Vs = -np.hstack([K1 @ (I - M @ C), -K1 @ M @ D + K2])       # v from [x_bar; w]
    Vy = -K1 @ M                                               # v from y
    A = np.vstack([P, Vs])
    Bu = np.vstack([Q, Vy])
    sel = np.zeros((used.sum(), 4))
    sel[np.arange(used.sum()), np.nonzero(used)[0]] = 1.0
    B = Bu @ sel
    Dk = Vy @ sel
    B_w = np.vstack([np.zeros((n, 4)), np.eye(4)])             # the held force is what was applied
    return A, B, Vs, Dk, B_w


def _zoh_plant(p: TableParameters, rate_hz: float, used: np.ndarray) -> tuple[np.ndarray, ...]:
    """The loop's ZOH plant (:func:`~avis.controllers.sampled.discrete_plant`), used sensor rows."""
    d = discrete_plant(p, rate_hz)
    return d.Ad, d.Bd, d.C[used], d.D[used]


def continuous_pattern(radius_hz: float, min_damping: float, n_pairs: int = 3) -> np.ndarray:
    """Complex-conjugate poles on a circle of radius ``radius_hz``, damping from min_damping to 0.9.

    All poles sit at the same distance from the origin (seed 6.3.2); distinct dampings keep
    every multiplicity at one.
    """
    top = max(0.9, min_damping)
    zetas = np.linspace(min_damping, top, n_pairs) if top > min_damping else np.full(n_pairs, min_damping)
    wn = 2 * np.pi * radius_hz
    upper = [-z * wn + 1j * wn * np.sqrt(max(1 - z * z, 0.0)) for z in zetas]
    out = []
    for s in upper:
        out += [s, np.conj(s)] if abs(s.imag) > 0 else [s, s]
    return np.array(out)


def place_rank_deficient(A: np.ndarray, B: np.ndarray, poles: np.ndarray) -> np.ndarray:
    """control.place for an input matrix of rank r < columns (four actuators, three coordinates).

    B = B_r W with B_r = U_r S_r full column rank and W = V_r^T (SVD); the poles are placed
    with B_r and the gain spread back with W^T, K = W^T K_r, so B K = B_r K_r and
    eig(A - B K) are the requested poles. Of the gains that do that it is the one with the
    smallest forces (the seed's spare degrees of freedom, 6.3.2, spent on control activity).
    Multiplicities must not exceed r (6.3.3).
    """
    U, s, Vt = np.linalg.svd(B, full_matrices=False)
    r = int(np.sum(s > s[0] * 1e-10))
    Br = U[:, :r] * s[:r]
    Kr = control.place(A, Br, poles)
    return Vt[:r].T @ Kr


def design_observer(p: TableParameters, spec: ObserverSpec, rate_hz: float,
                    sensor_mask: np.ndarray | None = None) -> ObserverDesign:
    """The seed's observer + pole-placement controller at the loop rate."""
    used = np.ones(4, dtype=bool) if sensor_mask is None else np.asarray(sensor_mask, dtype=bool)
    T = 1.0 / rate_hz
    Ad, Bd, C, D = _zoh_plant(p, rate_hz, used)
    st = structure(Ad, Bd, C, T)
    if not (st.controllable and st.observable):
        raise DesignError(f"plant is not controllable/observable with sensors {used.astype(int).tolist()}: "
                          f"{st.summary()}", "controllers.observer")
    if spec.observer_poles_z is not None:
        zo = np.asarray(spec.observer_poles_z, dtype=complex)
        so = np.log(zo) / T
    else:
        so = continuous_pattern(spec.observer_bandwidth_hz, spec.observer_damping)
        zo = np.exp(so * T)
    zc = np.exp(so / spec.controller_pole_ratio * T)           # seed 6.3.3: one third, mapped exactly
    try:
        L = place_rank_deficient(Ad.T, C.T, zo).T
        Kx = place_rank_deficient(Ad, Bd, zc)
    except ValueError as exc:
        raise DesignError(f"pole placement failed: {exc}", "controllers.observer") from None
    M = np.linalg.solve(Ad, L)
    A, B, Ck, Dk, B_w = realize(Ad, Bd, C, D, M, Kx @ Ad, Kx @ Bd, used)
    return ObserverDesign(Ad, Bd, C, D, M, Kx @ Ad, Kx @ Bd, Kx, zc, zo, A, B, Ck, Dk, B_w, st,
                          continuous_structure(p, used))


def continuous_structure(p: TableParameters, used: np.ndarray) -> Structure:
    """Eqs. (40)-(41) on the continuous model (35)-(36), as the seed states them."""
    ss = state_space(p)
    C, _ = ss.output("actuator_accel")
    return structure(ss.A, ss.B_u, C[used])


def floor_augmented(p: TableParameters, corner_hz: float) -> tuple[np.ndarray, ...]:
    """Continuous model of table + floor: state [x (6); q_f (3); q_f' (3)].

    q_f = [heave, phi_x, phi_y] of the base (a rigid lower plate, seed 3.1); the spring-point
    base motion is d = T_spring q_f. Floor acceleration noise drives
    q_f'' = -w^2 q_f - 2 w q_f' + nu (critically damped corner w), which keeps the model's
    rigid offsets of table and floor together observable from accelerations.

    Returns A (12x12), B_u (12x4), G_nu (12x3), C (4x12), D_u (4x4).
    """
    ss = state_space(p)
    m = build_matrices(p)
    Ts = m.T_spring
    C, Dfull = ss.output("actuator_accel")
    Du, Dd, Ddd = Dfull[:, 0:4], Dfull[:, 4:8], Dfull[:, 8:12]
    w = 2 * np.pi * corner_hz
    A = np.zeros((12, 12))
    A[:6, :6] = ss.A
    A[:6, 6:9] = ss.B_d @ Ts
    A[:6, 9:12] = ss.B_dd @ Ts
    A[6:9, 9:12] = np.eye(3)
    A[9:12, 6:9] = -w * w * np.eye(3)
    A[9:12, 9:12] = -2 * w * np.eye(3)
    Bu = np.vstack([ss.B_u, np.zeros((6, 4))])
    G = np.vstack([np.zeros((9, 3)), np.eye(3)])
    Ca = np.hstack([C, Dd @ Ts, Ddd @ Ts])
    return A, Bu, G, Ca, Du


def design_lqg(p: TableParameters, spec: LqgSpec, rate_hz: float, sensor_noise_m_per_s2: float,
               sensor_mask: np.ndarray | None = None) -> ObserverDesign:
    """LQR (Bryson weights on the table's absolute motion) + Kalman filter with a floor model."""
    used = np.ones(4, dtype=bool) if sensor_mask is None else np.asarray(sensor_mask, dtype=bool)
    T = 1.0 / rate_hz
    Ac, Bu, G, Ca, Du = floor_augmented(p, spec.floor_corner_hz)
    # ZOH for the force and the (piecewise constant) floor-noise sample.
    n = Ac.shape[0]
    big = np.zeros((n + 7, n + 7))
    big[:n, :n], big[:n, n:n + 4], big[:n, n + 4:] = Ac * T, Bu * T, G * T
    E = linalg.expm(big)
    Ad, Bd, Gd = E[:n, :n], E[:n, n:n + 4], E[:n, n + 4:]
    C, D = Ca[used], Du[used]
    st = structure(Ad, Bd, C, T)
    if not st.observable:
        raise DesignError(f"table + floor model is not observable with sensors {used.astype(int).tolist()}",
                          "controllers.lqg")
    # Kalman filter: floor acceleration (tilts scaled by the half spacings) and actuator force noise.
    hx, hy = p.L1_m / 2, p.L2_m / 2
    a = spec.floor_accel_noise_m_per_s2
    QN = linalg.block_diag(np.eye(4) * spec.force_noise_N**2, np.diag([a**2, (a / hy) ** 2, (a / hx) ** 2]))
    RN = np.eye(int(used.sum())) * sensor_noise_m_per_s2**2
    # scipy's Riccati solvers, with or without slycot: slycot's sb02md refuses this
    # ill-conditioned problem ("dimension of the solution does not equal N").
    Lp, P, Eo = control.dlqe(Ad, np.hstack([Bd, Gd]), C, QN, RN, method="scipy")
    M = P @ C.T @ np.linalg.inv(C @ P @ C.T + RN)
    # LQR on the delay-augmented plant [x; floor; w], weights on the table's absolute motion only.
    d, v = spec.displacement_scale_m, spec.velocity_scale_m_per_s
    qx = np.array([1 / d**2, (hy / d) ** 2, (hx / d) ** 2, 1 / v**2, (hy / v) ** 2, (hx / v) ** 2])
    Qa = np.zeros((n + 4, n + 4))
    Qa[:6, :6] = np.diag(qx)
    Aa = np.block([[Ad, Bd], [np.zeros((4, n)), np.zeros((4, 4))]])
    Ba = np.vstack([np.zeros((n, 4)), np.eye(4)])
    Ra = np.eye(4) / spec.force_scale_N**2
    try:
        Ka, _, Ec = control.dlqr(Aa, Ba, Qa, Ra, method="scipy")
    except Exception as exc:  # noqa: BLE001 - slycot/scipy raise different types
        raise DesignError(f"LQR design failed: {exc}", "controllers.lqg") from None
    K1, K2 = Ka[:, :n], Ka[:, n:]
    A, B, Ck, Dk, B_w = realize(Ad, Bd, C, D, M, K1, K2, used)
    return ObserverDesign(Ad, Bd, C, D, M, K1, K2, None, np.asarray(Ec), np.asarray(Eo), A, B, Ck, Dk, B_w, st,
                          continuous_structure(p, used))
