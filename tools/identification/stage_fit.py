"""A positioning stage in closed loop: its model, the loop's simulation and the instrumental fit.

A stage is a mass on a guide without a spring, driven by a motor through an amplifier,

    m x'' + D x' + dD |x'| + Fc tanh(x' / v_s) + dFc |tanh(x' / v_s)| + F0 = g u(t),

with the viscous friction D, its asymmetry dD (D + dD moving forward, D - dD backward), dry
friction Fc with its asymmetry dFc (the force opposing forward motion is Fc + dFc, backward
Fc - dFc), and a constant force F0 (cable drag, gravity on a tilted guide, an amplifier
offset). The candidates are :data:`STAGE_EFFECTS`, the one place they are registered. A free
mass has no static equilibrium, so the stage is recorded in closed loop: a PD position loop at
the recording's rate (the rig file's ``stage.controller``),

    u_k = kp e_k + kd (e_k - e_(k-1)) fs,   e_k = r_k - x_k   (x_k the encoder's reading),

u_k held over the next sample (zero-order hold). :func:`simulate_loop` runs that loop.

**Fit** (:func:`fit_stage`). The equation is linear in every parameter. At the samples the
central second difference of the position of a mass driven by a zero-order-held force is
exactly the mean of the two forces around the sample, (x_(k+1) - 2 x_k + x_(k-1)) fs^2 = (F_(k-1)
+ F_k) / (2 m), so the equation is written at sample k with the input (u_(k-1) + u_k) / 2 and the
velocity (x_(k+1) - x_(k-1)) fs / 2. In closed loop the recorded input is the controller's
output: it reacts to the encoder noise and to the force noise the loop has seen, so it is
correlated with the equation's error, and the acceleration carries the encoder's quantisation
noise twice differentiated; least squares on those regressors is biased (measured in
tests/tools/identification/test_stage_fit.py). Where the reference and the loop are known the
fit uses instrumental variables: the same regressors computed from the loop simulated from the
recorded reference with the current model (noise-free, so uncorrelated with the record's noise
and quantisation, yet correlated with the true regressors), iterated three times. Without them
the least-squares equation-error fit is used and the document says so.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np
import scipy.optimize


def _sign_smooth(v: np.ndarray, vs: float) -> np.ndarray:
    return np.tanh(v / vs)


#: The stage's candidate effects, registered once: name -> (model field, regressor of the velocity and
#: the friction velocity v_s); their physical readings are :func:`avis.tools.diagnosis.stage.reading`'s.
#: ``coulomb_friction`` is the single mount's effect of the same name and meaning (rig_fit.EFFECT_FIELDS).
#: :data:`STAGE_AFTER`: tried only once that effect is in (an asymmetry of an absent friction is none).
STAGE_EFFECTS: dict[str, tuple[str, Callable[[np.ndarray, float], np.ndarray]]] = {
    "coulomb_friction": ("coulomb_N", _sign_smooth),
    "coulomb_asymmetry": ("coulomb_asymmetry_N", lambda v, vs: np.abs(np.tanh(v / vs))),
    "viscous_asymmetry": ("damping_asymmetry_Ns_per_m", lambda v, vs: np.abs(v)),
    "force_offset": ("offset_N", lambda v, vs: np.ones_like(v)),
}
STAGE_AFTER = {"coulomb_asymmetry": "coulomb_friction"}
#: The effects that use the smoothed dry-friction law (and so the friction velocity v_s).
DRY = ("coulomb_friction", "coulomb_asymmetry")
#: Linear fields, in the order of the rig file's fit names m, D, gain.
STAGE_LINEAR = {"m": "mass_kg", "D": "damping_Ns_per_m", "gain": "input_gain_N_per_unit"}
#: Smoothing of the dry-friction law, as a fraction of the record's rms velocity.
FRICTION_VELOCITY_FRACTION = 0.05


@dataclass(frozen=True)
class StageModel:
    """The stage's model (module docstring), in the recording's units after calibration.

    Attributes
    ----------
    mass_kg, damping_Ns_per_m, input_gain_N_per_unit : float
        m, D, g.
    coulomb_N, coulomb_asymmetry_N : float
        Fc and dFc: dry friction Fc + dFc against forward motion, Fc - dFc against backward.
    damping_asymmetry_Ns_per_m : float
        dD: viscous friction D + dD forward, D - dD backward.
    offset_N : float
        F0, a constant force against the positive direction.
    friction_velocity_m_per_s : float
        v_s of the smoothed dry-friction law.
    """

    mass_kg: float
    damping_Ns_per_m: float
    input_gain_N_per_unit: float = 1.0
    coulomb_N: float = 0.0
    coulomb_asymmetry_N: float = 0.0
    damping_asymmetry_Ns_per_m: float = 0.0
    offset_N: float = 0.0
    friction_velocity_m_per_s: float = 1e-3

    def friction(self, v: np.ndarray) -> np.ndarray:
        """The force the guide exerts against the motion at velocity ``v`` (without m x'') [N]."""
        v = np.asarray(v, float)
        out = self.damping_Ns_per_m * v
        for name, (fld, phi) in STAGE_EFFECTS.items():
            c = getattr(self, fld)
            if c:
                out = out + c * phi(v, self.friction_velocity_m_per_s)
        return out


@dataclass(frozen=True)
class Loop:
    """The PD position loop that recorded the stage (module docstring).

    Attributes
    ----------
    kp_unit_per_m, kd_unit_s_per_m : float
        Proportional and derivative gains (controller output per metre, per metre per second).
    """

    kp_unit_per_m: float
    kd_unit_s_per_m: float = 0.0


@dataclass(frozen=True)
class LoopRun:
    """Outcome of :func:`simulate_loop` at the samples: true and read position, controller output."""

    x: np.ndarray = field(repr=False)
    x_read: np.ndarray = field(repr=False)
    u: np.ndarray = field(repr=False)


def simulate_loop(model: StageModel, loop: Loop, r: np.ndarray, fs: float, *, substeps: int = 10,
                  force_noise: np.ndarray | None = None, quantum_m: float = 0.0, x0: float | None = None) -> LoopRun:
    """The stage in its PD loop, driven by the reference ``r`` (module docstring).

    Parameters
    ----------
    model : StageModel
    loop : Loop
    r : ndarray, shape (n,)
        Position reference at the samples [m].
    fs : float
        Loop and recording rate [Hz].
    substeps : int
        Midpoint (second-order Runge-Kutta) steps per sample for the mass and its friction.
    force_noise : ndarray, shape (n,), optional
        A force [N] added to g u_k over sample k (the amplifier's and the guide's noise).
    quantum_m : float
        Encoder resolution: the controller and the record see round(x / q) q (0: exact).
    x0 : float, optional
        Start position (default r[0]), at rest; the derivative term starts at the second sample.

    Returns
    -------
    LoopRun
    """
    m, g = model.mass_kg, model.input_gain_N_per_unit
    kp, kd = loop.kp_unit_per_m, loop.kd_unit_s_per_m * fs
    h = 1.0 / (fs * max(1, int(substeps)))
    ns = max(1, int(substeps))
    D, dD = model.damping_Ns_per_m, model.damping_asymmetry_Ns_per_m
    fc, dfc, f0, vs = model.coulomb_N, model.coulomb_asymmetry_N, model.offset_N, model.friction_velocity_m_per_s
    tanh = math.tanh
    rl = np.asarray(r, float).tolist()
    nl = np.zeros(len(rl)).tolist() if force_noise is None else np.asarray(force_noise, float).tolist()
    n = len(rl)
    xs, xr, us = np.empty(n), np.empty(n), np.empty(n)
    x = rl[0] if x0 is None else float(x0)
    v = 0.0
    e_prev = None

    def acc(vv: float, F: float) -> float:
        t = tanh(vv / vs) if (fc or dfc) else 0.0
        return (F - D * vv - dD * abs(vv) - fc * t - dfc * abs(t) - f0) / m

    for k in range(n):
        xq = round(x / quantum_m) * quantum_m if quantum_m > 0 else x
        e = rl[k] - xq
        uk = kp * e + (kd * (e - e_prev) if e_prev is not None else 0.0)
        e_prev = e
        xs[k], xr[k], us[k] = x, xq, uk
        F = g * uk + nl[k]
        for _ in range(ns):
            a1 = acc(v, F)
            vm = v + 0.5 * h * a1
            a2 = acc(vm, F)
            x += h * vm
            v += h * a2
    return LoopRun(xs, xr, us)


@dataclass(frozen=True)
class StageRegressors:
    """The equation's regressors at samples 1..n-2 (module docstring): input, acceleration, velocity."""

    u: np.ndarray = field(repr=False)
    a: np.ndarray = field(repr=False)
    v: np.ndarray = field(repr=False)


def regressors(u: np.ndarray, x: np.ndarray, fs: float) -> StageRegressors:
    """Mean input (u_(k-1) + u_k) / 2, central second difference and central difference of x at 1..n-2."""
    u, x = np.asarray(u, float), np.asarray(x, float)
    return StageRegressors(0.5 * (u[:-2] + u[1:-1]), (x[2:] - 2 * x[1:-1] + x[:-2]) * fs * fs,
                           (x[2:] - x[:-2]) * fs / 2)


def inverse_force(model: StageModel, reg: StageRegressors) -> np.ndarray:
    """The force the model predicts from the recorded motion, m x'' + friction(x'), over g: in input units."""
    return (model.mass_kg * reg.a + model.friction(reg.v)) / model.input_gain_N_per_unit


@dataclass(frozen=True)
class StageFit:
    """Outcome of :func:`fit_stage`.

    Attributes
    ----------
    model : StageModel
    std : dict
        Standard deviation of each fitted field (the estimator's covariance).
    fitted : tuple of str
        Fitted model fields.
    method : str
        ``instrumental`` or ``equation_error``.
    rss : float
        Residual sum of squares of the equation error [N^2].
    dof : int
        Rows minus fitted columns.
    """

    model: StageModel
    std: dict[str, float]
    fitted: tuple[str, ...]
    method: str
    rss: float
    dof: int


def _columns(model: StageModel, reg: StageRegressors, free: Sequence[str], effects: Sequence[str]):
    """Columns of the free fields and the right-hand side of g u - m a - friction = 0."""
    vs = model.friction_velocity_m_per_s
    cols = {"input_gain_N_per_unit": reg.u, "mass_kg": -reg.a, "damping_Ns_per_m": -reg.v}
    for e in effects:
        fld, phi = STAGE_EFFECTS[e]
        cols[fld] = -phi(reg.v, vs)
    names = [nm for nm in STAGE_LINEAR.values() if nm in free] + [STAGE_EFFECTS[e][0] for e in effects]
    rhs = -sum(getattr(model, nm) * cols[nm] for nm in STAGE_LINEAR.values() if nm not in free)
    return names, np.column_stack([cols[nm] for nm in names]), np.asarray(rhs) * np.ones_like(reg.u)


def fit_stage(u: np.ndarray, x: np.ndarray, fs: float, start: StageModel, *, free: Sequence[str],
              effects: Sequence[str] = (),
              instruments: "StageRegressors | Callable[[StageModel], StageRegressors] | None" = None,
              iterations: int = 3, rows: slice = slice(None)) -> StageFit:
    """Fit the stage's equation to a record of input and position (module docstring).

    Parameters
    ----------
    u, x : ndarray, shape (n,)
        Controller output (recorded units after calibration) and encoder position [m].
    fs : float
    start : StageModel
        Start values; fields not in ``free`` stay at them (``friction_velocity_m_per_s`` too).
    free : sequence of str
        Linear fields fitted (values of :data:`STAGE_LINEAR`), never both mass and gain.
    effects : sequence of str
        Keys of :data:`STAGE_EFFECTS` fitted along.
    instruments : StageRegressors or callable, optional
        The regressors of the noise-free loop simulated from the reference (fixed), or model ->
        those regressors (refined ``iterations`` times with the updated model); without them
        least squares (``equation_error``).
    iterations : int
        Instrument refinements when ``instruments`` is a callable.
    rows : slice
        The samples of the regressors to use (a block of the record).

    Returns
    -------
    StageFit
    """
    if "mass_kg" in free and "input_gain_N_per_unit" in free:
        raise ValueError("stage: only gain / m is in the data under force input; fix the mass or the gain")
    reg_all = regressors(u, x, fs)
    reg = StageRegressors(reg_all.u[rows], reg_all.a[rows], reg_all.v[rows])
    model = start
    rounds = iterations if callable(instruments) else 1
    # The dry-friction law's smoothing v_s is profiled: a grid over the record's velocity range,
    # the equation error's smallest sum of squares (a wrong v_s trades friction for damping).
    v_rms = float(np.std(reg.v)) or 1.0
    grid = (v_rms * np.logspace(-3, -0.5, 16) if any(e in DRY for e in effects)
            else [start.friction_velocity_m_per_s])
    for _ in range(rounds):
        zreg = None
        if instruments is not None:
            zi = instruments if isinstance(instruments, StageRegressors) else instruments(model)
            zreg = StageRegressors(zi.u[rows], zi.a[rows], zi.v[rows])
        def at(vs: float, base: StageModel = model, zr: StageRegressors | None = zreg):
            return _solve(replace(base, friction_velocity_m_per_s=float(vs)), reg, zr, free, effects)

        trials = [at(vs) for vs in grid]
        i = int(np.argmin([t[1] for t in trials]))
        best = trials[i]
        if len(grid) > 1:  # refined between the grid's neighbours of the best point
            lo, hi = np.log(grid[max(i - 1, 0)]), np.log(grid[min(i + 1, len(grid) - 1)])
            res = scipy.optimize.minimize_scalar(lambda lv: at(np.exp(lv))[1], bounds=(lo, hi), method="bounded",
                                                 options={"xatol": 0.01})
            refined = at(float(np.exp(res.x)))
            best = refined if refined[1] < best[1] else best
        model, rss, names, cov, dof = best
        if model.mass_kg <= 0 or model.input_gain_N_per_unit <= 0:
            break
    std = {nm: float(np.sqrt(max(cov[i, i], 0.0))) for i, nm in enumerate(names)}
    return StageFit(model, std, tuple(names), "instrumental" if instruments is not None else "equation_error",
                    rss, dof)


def _solve(model: StageModel, reg: StageRegressors, zreg: StageRegressors | None, free: Sequence[str],
           effects: Sequence[str]) -> tuple[StageModel, float, list[str], np.ndarray, int]:
    """One (instrumental) least-squares solve: model, residual sum of squares, names, covariance, dof."""
    names, A, b = _columns(model, reg, free, effects)
    Z = _columns(model, zreg, free, effects)[1] if zreg is not None else A
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    Zs, As = Z / scale, A / scale
    inv = np.linalg.pinv(Zs.T @ As)
    theta = inv @ (Zs.T @ b) / scale
    resid = b - A @ theta
    dof = max(1, b.size - len(names))
    rss = float(resid @ resid)
    # The instrumental estimator's covariance, sigma^2 (Z'A)^-1 Z'Z (Z'A)^-T (least squares when Z = A).
    cov = (rss / dof) * inv @ (Zs.T @ Zs) @ inv.T / np.outer(scale, scale)
    return replace(model, **{nm: float(t) for nm, t in zip(names, theta)}), rss, names, cov, int(dof)
