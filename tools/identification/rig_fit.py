"""Time-domain models of the single-mount rig with its nonlinear effects: fit and simulation.

The rig (seed section 4.2, eq. 14 for one corner) with the physics a linear model leaves out:

    m x'' + D x' + K x + k2 x^2 + k3 x^3 + k5 x^5 + c3 x'^3 + Fc tanh(x' / v_s) = g u(t)

K is the total stiffness k + ka (in parallel on one mount), g the force per unit of the
recorded input (1 for newtons, a force constant for volts). ``k3`` is the hardening spring
(``cubic_stiffness``), ``k2`` an asymmetric spring (``quadratic_stiffness``), ``k5`` the next
odd term of a polynomial spring (``quintic_stiffness``), ``c3`` damping that grows with the
velocity (``cubic_damping``), ``Fc`` dry friction (``coulomb_friction``, smoothed over v_s so
the integrator stays accurate).

**Fit** (:func:`fit_equation_error`): the equation above is linear in every parameter, so it
is solved as one weighted least-squares problem in the frequency domain (equation error on
the DFT lines of the record). Three measures keep it honest on sampled data at rates only a
few times the band:

* the derivatives are exact: (j w)^k X on the DFT lines, not finite differences, whose error
  at a third of the sample rate would be tens of percent;
* the nonlinear regressors (x^3, x^2, tanh(v / v_s)) are formed on a band-limited
  interpolation of x at ``oversample`` times the rate and cut back to the record's lines, so
  their harmonics above the Nyquist frequency do not alias into the fit;
* the leakage of a record that is not periodic adds a smooth term to the equation error
  (Pintelon and Schoukens, section 6.3: a polynomial in j w of degree below the model order),
  fitted along as two free complex coefficients; and the lines are weighted by 1 / |m (j w)^2
  + D j w + K| of the previous iterate (Sanathanan-Koerner), which turns the equation error
  into an output error, so lines near the resonance are not overweighted.

**Simulation** (:func:`simulate`): the input is interpolated band-limited to ``oversample``
times the rate (``scipy.signal.resample_poly``); the linear part is discretised exactly for a
first-order hold (``scipy.linalg.expm`` of the augmented matrix) and the nonlinear force enters
as a further first-order-held input, solved implicitly at each step (Newton on the position),
which makes the scheme second order in the nonlinear term. Linear models run through
``scipy.signal.dlsim``. The test suite checks the simulator against ``scipy.integrate.solve_ivp``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
import scipy.linalg
import scipy.signal

#: Nonlinear effects of the rig, name -> model field.
EFFECT_FIELDS = {"cubic_stiffness": "cubic_N_per_m3", "quadratic_stiffness": "quadratic_N_per_m2",
                 "coulomb_friction": "coulomb_N", "cubic_damping": "cubic_damping_Ns3_per_m3",
                 "quintic_stiffness": "quintic_N_per_m5"}
#: The measurement layer's timing offset between input and output (a linear effect): name and model field.
TIMING_EFFECT, TIMING_FIELD = "timing_offset", "input_delay_s"
#: Oversampling of the simulation and of the nonlinear regressors.
OVERSAMPLE = 4


@dataclass(frozen=True)
class RigModel:
    """The single-mount rig's time-domain model (units of the recording after calibration).

    Attributes
    ----------
    mass_kg, stiffness_N_per_m, damping_Ns_per_m, input_gain_N_per_unit : float
        m, K = k + ka, D, g of the equation in the module docstring.
    cubic_N_per_m3, quadratic_N_per_m2, coulomb_N : float
        k3, k2, Fc (0: effect absent).
    friction_velocity_m_per_s : float
        v_s of the smoothed friction law.
    cubic_damping_Ns3_per_m3, quintic_N_per_m5 : float
        c3 and k5 (0: effect absent).
    input_delay_s : float
        tau: the rig responds to u(t - tau) (a timing offset between the input and output channels).
    """

    mass_kg: float
    stiffness_N_per_m: float
    damping_Ns_per_m: float
    input_gain_N_per_unit: float = 1.0
    cubic_N_per_m3: float = 0.0
    quadratic_N_per_m2: float = 0.0
    coulomb_N: float = 0.0
    friction_velocity_m_per_s: float = 1e-3
    cubic_damping_Ns3_per_m3: float = 0.0
    quintic_N_per_m5: float = 0.0
    input_delay_s: float = 0.0

    @property
    def linear(self) -> bool:
        return all(getattr(self, f) == 0 for f in EFFECT_FIELDS.values())

    @property
    def natural_frequency_hz(self) -> float:
        return float(np.sqrt(max(self.stiffness_N_per_m, 0.0) / self.mass_kg) / (2 * np.pi))

    @property
    def damping_ratio(self) -> float:
        return float(self.damping_Ns_per_m / (2 * np.sqrt(max(self.stiffness_N_per_m, 1e-300) * self.mass_kg)))

    def frf(self, freqs_hz: np.ndarray) -> np.ndarray:
        """Displacement per input unit of the linear part, g / (m s^2 + D s + K)."""
        s = 2j * np.pi * np.asarray(freqs_hz, float)
        return self.input_gain_N_per_unit / (self.mass_kg * s**2 + self.damping_Ns_per_m * s + self.stiffness_N_per_m)


def _foh_matrices(m: RigModel, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A = np.array([[0.0, 1.0], [-m.stiffness_N_per_m / m.mass_kg, -m.damping_Ns_per_m / m.mass_kg]])
    B = np.array([0.0, 1.0 / m.mass_kg])
    aug = np.zeros((4, 4))
    aug[:2, :2], aug[:2, 2], aug[2, 3] = A, B, 1.0
    E = scipy.linalg.expm(aug * h)
    Phi, M12, M13 = E[:2, :2], E[:2, 2], E[:2, 3]
    return Phi, M12 - M13 / h, M13 / h  # x+ = Phi x + Ga w + Gb w+ for w linear over the step


def choose_oversample(u: np.ndarray, sample_rate_hz: float, natural_frequency_hz: float, *, max_factor: int = 8) -> int:
    """Integration steps per sample for :func:`simulate`: the fewest that keep the scheme accurate.

    The first-order hold and the implicit step err as (w h)^2: steps of at most 1/14 of a
    period of the highest frequency that carries the input's power (99 % of it) and of 1/33 of
    the resonance period keep that error near 0.1 % (the Silverbox at 610 Hz: 5 steps).
    """
    U = np.abs(np.fft.rfft(np.asarray(u, float) - np.mean(u))) ** 2
    f = np.fft.rfftfreq(np.size(u), 1.0 / sample_rate_hz)
    c = np.cumsum(U)
    f_top = float(f[np.searchsorted(c, 0.99 * c[-1])]) if c[-1] > 0 else 0.0
    need = max(14.0 * f_top, 33.0 * natural_frequency_hz) / sample_rate_hz
    return int(min(max_factor, max(1, np.ceil(need))))


def delay(u: np.ndarray, samples: float) -> np.ndarray:
    """u(t - samples / fs), band-limited (a phase shift on the DFT lines; the record's end wraps into its
    first ``samples``, which the simulation's warm-up covers)."""
    u = np.asarray(u, float)
    n = u.size
    k = np.fft.rfftfreq(n)
    return np.fft.irfft(np.fft.rfft(u) * np.exp(-2j * np.pi * k * samples), n)


def upsample(u: np.ndarray, factor: int) -> np.ndarray:
    """Band-limited interpolation to ``factor`` times the rate (polyphase FIR, Kaiser window)."""
    return scipy.signal.resample_poly(np.asarray(u, float), factor, 1) if factor > 1 else np.asarray(u, float)


def simulate(model: RigModel, u: np.ndarray, sample_rate_hz: float, *, oversample: int = OVERSAMPLE,
             output: str = "disp") -> np.ndarray:
    """Response of the rig to the recorded input, from rest, at the recording's samples.

    Parameters
    ----------
    model : RigModel
    u : ndarray, shape (n,)
        Input in recorded units (mean removed by the caller when it carries an offset).
    sample_rate_hz : float
    oversample : int
        Integration steps per sample (the input is interpolated band-limited between samples).
    output : str
        ``disp`` (x) or ``accel`` (x'').

    Returns
    -------
    ndarray, shape (n,)
    """
    if output not in ("disp", "accel"):
        raise ValueError(f"output must be disp or accel, got {output!r}")
    R = max(1, int(oversample))
    h = 1.0 / (sample_rate_hz * R)
    if model.input_delay_s:
        u = delay(u, model.input_delay_s * sample_rate_hz)
    w = model.input_gain_N_per_unit * upsample(u, R)
    Phi, Ga, Gb = _foh_matrices(model, h)
    if model.linear:
        # x_{k+1} = Phi x_k + Ga w_k + Gb w_{k+1} as transfer functions from w (lfilter runs in C).
        wnext = np.concatenate([w[1:], w[-1:]])
        states = []
        for row in (np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]])):
            na, den = scipy.signal.ss2tf(Phi, Ga[:, None], row, np.zeros((1, 1)))
            nb, _ = scipy.signal.ss2tf(Phi, Gb[:, None], row, np.zeros((1, 1)))
            states.append(scipy.signal.lfilter(na[0], den, w) + scipy.signal.lfilter(nb[0], den, wnext))
        pos, vel = states
        force = w  # the force on the linear part: applied minus nonlinear (none here)
    else:
        pos, vel, force = _simulate_nonlinear(model, w, Phi, Ga, Gb)
    if output == "disp":
        return pos[::R].copy()
    acc = (force - model.damping_Ns_per_m * vel - model.stiffness_N_per_m * pos) / model.mass_kg
    return acc[::R].copy()


def _simulate_nonlinear(m: RigModel, w: np.ndarray, Phi: np.ndarray, Ga: np.ndarray, Gb: np.ndarray):
    """The implicit first-order-hold recursion of :func:`simulate`, in plain floats (fastest in CPython)."""
    p00, p01, p10, p11 = map(float, Phi.ravel())
    ga0, ga1, gb0, gb1 = float(Ga[0]), float(Ga[1]), float(Gb[0]), float(Gb[1])
    k3, k2, fc, vs = m.cubic_N_per_m3, m.quadratic_N_per_m2, m.coulomb_N, m.friction_velocity_m_per_s
    k5, c3 = m.quintic_N_per_m5, m.cubic_damping_Ns3_per_m3
    tanh = math.tanh
    n = w.size
    pos = np.empty(n)
    vel = np.empty(n)
    net = np.empty(n)  # the applied force minus the nonlinear force: the linear part's input
    wl = w.tolist()
    x, v = 0.0, 0.0
    wk = wl[0] - (fc * tanh(0.0) if fc else 0.0)
    fx = 0.0  # nonlinear force at the current state
    for k in range(n):
        pos[k], vel[k], net[k] = x, v, wk
        if k + 1 == n:
            break
        F = wl[k + 1]
        c0 = p00 * x + p01 * v + ga0 * wk + gb0 * F
        c1 = p10 * x + p11 * v + ga1 * wk + gb1 * F
        # Friction from the predicted velocity (explicit in v), springs implicit in the position:
        # Newton on p + gb0 f(p) = c0 from the explicit guess (two steps reach round-off here,
        # since gb0 f'(p) is of order (w h)^2 / 6 per step).
        vp = c1 - gb1 * fx
        ff = (fc * tanh(vp / vs) if fc else 0.0) + c3 * vp * vp * vp
        p = c0 - gb0 * fx
        for _ in range(2):
            p2 = p * p
            p -= ((p + gb0 * (k3 * p2 * p + k2 * p2 + k5 * p2 * p2 * p + ff) - c0)
                  / (1.0 + gb0 * (3.0 * k3 * p2 + 2.0 * k2 * p + 5.0 * k5 * p2 * p2)))
        p2 = p * p
        fx = k3 * p2 * p + k2 * p2 + k5 * p2 * p2 * p + ff
        x, v, wk = p, c1 - gb1 * fx, F - fx
    return pos, vel, net


@dataclass(frozen=True)
class EquationErrorFit:
    """Outcome of :func:`fit_equation_error`.

    Attributes
    ----------
    model : RigModel
    std : dict
        Standard deviation of each fitted model field (from the weighted least-squares
        covariance, scaled by the residual variance).
    fitted : tuple of str
        Model fields that were fitted.
    n_lines : int
        DFT lines used.
    rss : float
        Weighted residual sum of squares of the last iteration (an output error in effect).
    dof : int
        Real residual rows minus fitted columns (free parameters and leakage terms) of that fit.
    """

    model: RigModel
    std: dict[str, float]
    fitted: tuple[str, ...]
    n_lines: int = 0
    corr: np.ndarray | None = field(default=None, repr=False)
    rss: float = float("nan")
    dof: int = 0


def _band_limited_regressors(y: np.ndarray, fs: float, effects: Sequence[str], R: int, nlines: int,
                             v_scale: float) -> dict[str, np.ndarray]:
    """DFT lines 0..nlines-1 of x^3, x^2, x^5, x'^3, tanh(v / v_s), formed at R times the rate without aliasing."""
    xu = upsample(y, R)
    out = {}
    for e in effects:
        if e == TIMING_EFFECT:  # linear: no regressor of its own
            continue
        if e == "cubic_stiffness":
            phi = xu**3
        elif e == "quadratic_stiffness":
            phi = xu**2
        elif e == "quintic_stiffness":
            phi = xu**5
        elif e == "cubic_damping":
            phi = np.gradient(xu, 1.0 / (fs * R)) ** 3
        elif e == "coulomb_friction":
            vu = np.gradient(xu, 1.0 / (fs * R))
            phi = np.tanh(vu / v_scale)
        else:
            raise ValueError(f"unknown rig effect {e!r}; known: {', '.join(EFFECT_FIELDS)}")
        # Lines of the oversampled record's DFT at the same frequencies, rescaled to n samples.
        out[e] = np.fft.rfft(phi)[:nlines] / R
    return out


LINEAR_FIELDS = ("input_gain_N_per_unit", "mass_kg", "damping_Ns_per_m", "stiffness_N_per_m")


@dataclass(frozen=True)
class Lines:
    """The DFT lines of a record that the equation-error fit uses, computed once per record.

    Attributes
    ----------
    s : ndarray, complex
        j w of each line [rad/s].
    X, U : ndarray, complex
        Output and input DFT at the lines.
    phis : dict
        Effect -> band-limited DFT of its regressor at the lines.
    v_scale : float
        v_s of the smoothed friction regressor.
    """

    s: np.ndarray = field(repr=False)
    X: np.ndarray = field(repr=False)
    U: np.ndarray = field(repr=False)
    phis: dict[str, np.ndarray] = field(repr=False)
    v_scale: float = 1.0
    output: str = "disp"


def record_lines(u: np.ndarray, y: np.ndarray, sample_rate_hz: float, *, effects: Sequence[str] = tuple(EFFECT_FIELDS),
                 max_fraction_of_nyquist: float = 0.9, oversample: int = OVERSAMPLE, output: str = "disp",
                 model: RigModel | None = None) -> Lines:
    """DFT lines of input, output and the effects' regressors (see :func:`fit_equation_error`).

    With ``output="accel"`` the displacement is the output's DFT over (j w)^2, and the
    regressors need x(t) itself, formed as the comment in the code says.
    """
    if output not in ("disp", "accel"):
        raise ValueError(f"output must be disp or accel, got {output!r}")
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    n = y.size
    fs = float(sample_rate_hz)
    k = np.arange(1, int(max_fraction_of_nyquist * (n // 2)) + 1)
    s_all = 2j * np.pi * np.fft.rfftfreq(n, 1.0 / fs)
    Yall = np.fft.rfft(y)
    if output == "accel":
        # Below half the resonance the double integration of a record that is not periodic is
        # swamped by its leakage ((a + b s) / s^2 from the ends) and by noise / w^2, while the
        # mount moves quasi-statically there: x comes from the linear model's response to the
        # input below f_n / 2 (without a model those lines are left out), from Y / s^2 above.
        f = s_all.imag / (2 * np.pi)
        cut = model.natural_frequency_hz / 2 if model is not None else 0.0
        above = f > max(cut, f[1] if n > 2 else 0.0)
        Xall = np.zeros_like(Yall)
        Xall[above] = Yall[above] / s_all[above] ** 2
        if model is not None:
            below = ~above
            below[0] = False
            Xall[below] = model.frf(f[below]) * np.fft.rfft(u)[below]
        x = np.fft.irfft(Xall, n)
    else:
        Xall, x = Yall, y
    v_scale = 0.05 * float(np.std(np.gradient(x, 1.0 / fs))) or 1.0
    phis = {e: v[k] for e, v in _band_limited_regressors(x, fs, effects, oversample, n // 2 + 1, v_scale).items()}
    X = Yall[k] / s_all[k] ** 2 if output == "accel" else Yall[k]
    return Lines(s_all[k], X, np.fft.rfft(u)[k], phis, v_scale, output)


def fit_equation_error(u: np.ndarray, y: np.ndarray, sample_rate_hz: float, start: RigModel, *,
                       free: Sequence[str] = ("input_gain_N_per_unit", "damping_Ns_per_m", "stiffness_N_per_m"),
                       effects: Sequence[str] = (), iterations: int = 4,
                       max_fraction_of_nyquist: float = 0.9, oversample: int = OVERSAMPLE,
                       lines: Lines | None = None, output: str = "disp") -> EquationErrorFit:
    """Fit the rig's equation (module docstring) to a record of input and displacement or acceleration.

    Parameters
    ----------
    u, y : ndarray, shape (n,)
        Input and displacement output, offsets removed.
    sample_rate_hz : float
    start : RigModel
        Start values: fields not in ``free`` keep their values; the weights of the first
        iteration come from its linear part.
    free : sequence of str
        Linear fields fitted (of :data:`LINEAR_FIELDS`). Under force input only ratios to m
        are in the data, so ``mass_kg`` and ``input_gain_N_per_unit`` are never both free.
    effects : sequence of str
        Nonlinear effects fitted along (keys of :data:`EFFECT_FIELDS`).
    iterations : int
        Sanathanan-Koerner reweighting rounds.
    max_fraction_of_nyquist : float
        Lines above this fraction of the Nyquist frequency are left out.
    lines : Lines, optional
        :func:`record_lines` of this record, when several fits share it (u and y unused then).
    output : str
        ``disp`` or ``accel``: what ``y`` measures.

    Returns
    -------
    EquationErrorFit
    """
    free_lin = [nm for nm in LINEAR_FIELDS if nm in free]
    unknown = set(free) - set(LINEAR_FIELDS)
    if unknown or ("mass_kg" in free_lin and "input_gain_N_per_unit" in free_lin):
        raise ValueError(f"free must be linear fields {LINEAR_FIELDS} without both mass_kg and "
                         f"input_gain_N_per_unit, got {tuple(free)}")
    if lines is None:
        lines = record_lines(u, y, sample_rate_hz, effects=effects, max_fraction_of_nyquist=max_fraction_of_nyquist,
                             oversample=oversample, output=output)
    s, X, U, v_scale = lines.s, lines.X, lines.U, lines.v_scale
    phis = lines.phis
    timing = TIMING_EFFECT in effects
    effects = [e for e in effects if e != TIMING_EFFECT]
    w0 = 2 * np.pi * start.natural_frequency_hz or 1.0
    free = free_lin + [EFFECT_FIELDS[e] for e in effects]
    leak = [np.ones_like(s), s / w0]
    if lines.output == "accel":  # X = Y / s^2 adds the integration constants' leakage, (a + b s) / s^2
        leak += [w0 / s, (w0 / s) ** 2]

    def system(m: RigModel) -> tuple[np.ndarray, np.ndarray]:
        # Columns: free parameters, the timing correction, then the leakage polynomial c0 + c1 (s / w0).
        # The input delayed by the current tau, U exp(-s tau); a correction dtau enters linearised,
        # g U exp(-s tau) (1 - s dtau), as the column -s U exp(-s tau) with coefficient g dtau.
        Ut = U * np.exp(-s * m.input_delay_s) if m.input_delay_s else U
        cols = {"input_gain_N_per_unit": Ut, "mass_kg": -(s**2) * X, "damping_Ns_per_m": -s * X,
                "stiffness_N_per_m": -X}
        for e in effects:
            cols[EFFECT_FIELDS[e]] = -phis[e]
        rhs = -sum(getattr(start, nm) * cols[nm] for nm in LINEAR_FIELDS if nm not in free_lin)
        extra = [-s * Ut] if timing else []
        return np.column_stack([cols[nm] for nm in free] + extra + leak), np.asarray(rhs) * np.ones_like(s)

    model = start
    cov = None
    for _ in range(max(1, iterations + (2 if timing else 0))):
        Acomplex, rhs = system(model)
        den = model.mass_kg * s**2 + model.damping_Ns_per_m * s + model.stiffness_N_per_m
        # Output error in the measured quantity: displacement, or acceleration (|s|^2 X).
        wt = (np.abs(s) ** 2 if lines.output == "accel" else 1.0) / np.maximum(np.abs(den), 1e-300)
        Aw = Acomplex * wt[:, None]
        bw = rhs * wt
        A = np.vstack([Aw.real, Aw.imag])
        b = np.concatenate([bw.real, bw.imag])
        # Normal equations of the column-scaled problem: a few columns, tens of thousands of rows.
        colscale = np.linalg.norm(A, axis=0)
        colscale[colscale == 0] = 1.0
        As = A / colscale
        AtA = As.T @ As
        AtA_inv = np.linalg.pinv(AtA)
        theta = (AtA_inv @ (As.T @ b)) / colscale
        resid = b - A @ theta
        dof = max(1, b.size - theta.size)
        sigma2 = float(resid @ resid) / dof
        cov = sigma2 * AtA_inv / np.outer(colscale, colscale)
        model = replace(model, **{nm: float(v) for nm, v in zip(free, theta[: len(free)])})
        if timing:
            g = model.input_gain_N_per_unit
            model = replace(model, input_delay_s=model.input_delay_s + float(theta[len(free)]) / g)
        if model.mass_kg <= 0 or model.stiffness_N_per_m <= 0:
            break
    if timing and cov is not None:
        # The delay's variance from its correction's, (std of g dtau) / |g|.
        k = len(free)
        cov = cov.copy()
        cov[k, :] /= model.input_gain_N_per_unit
        cov[:, k] /= model.input_gain_N_per_unit
        free = free + ["input_delay_s"]
    if "coulomb_N" in free:
        model = replace(model, friction_velocity_m_per_s=v_scale)
    std = {nm: float(np.sqrt(max(cov[i, i], 0.0))) for i, nm in enumerate(free)} if cov is not None else {}
    d = np.sqrt(np.clip(np.diag(cov)[: len(free)], 1e-300, None)) if cov is not None else np.ones(len(free))
    corr = cov[: len(free), : len(free)] / np.outer(d, d) if cov is not None else None
    return EquationErrorFit(model, std, tuple(free), int(s.size), corr, float(sigma2 * dof), int(dof))


@dataclass(frozen=True)
class SimulationError:
    """Simulation error of one model on a held-out part of the record.

    Attributes
    ----------
    rms : float
        Root mean square of measured minus simulated output (recorded units).
    nrmse : float
        rms / rms of the measured output (offset removed) over the scored samples.
    error : ndarray
        Measured minus simulated, over the scored samples.
    mean : float
        Mean of the error (a constant offset the model leaves; 0 when offsets were removed).
    """

    rms: float
    nrmse: float
    error: np.ndarray = field(repr=False)
    mean: float = 0.0


def held_out_error(model: RigModel, u: np.ndarray, y: np.ndarray, sample_rate_hz: float, start: int, stop: int, *,
                   warmup: int, output: str = "disp", oversample: int = OVERSAMPLE,
                   offsets: tuple[float, float] | None = None) -> SimulationError:
    """Simulate from ``start - warmup`` (from rest) and score samples [start, stop).

    The warm-up lets the initial condition decay, so the score measures the model, not the
    unknown state at the first held-out sample. Without ``offsets`` the means are removed over
    the scored samples; with ``offsets = (u0, y0)`` the model is the complete one, y = y0 +
    x(u - u0), and the error is scored as it is (its mean is what the offsets leave).
    """
    a = max(0, start - warmup)
    u0, y0 = offsets if offsets is not None else (0.0, 0.0)
    with np.errstate(all="ignore"):
        sim = simulate(model, u[a:stop] - u0, sample_rate_hz, oversample=oversample, output=output)[start - a:] + y0
    meas = y[start:stop]
    if not np.all(np.isfinite(sim)):  # an unstable fit (negative stiffness or damping) diverges
        return SimulationError(float("inf"), float("inf"), np.full(meas.size, np.nan), float("inf"))
    err = (meas - sim) if offsets is not None else (meas - meas.mean()) - (sim - sim.mean())
    rms = float(np.sqrt(np.mean(err**2)))
    return SimulationError(rms, rms / max(float(np.std(meas)), 1e-300), err, float(np.mean(err)))
