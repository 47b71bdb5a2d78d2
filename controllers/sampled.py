"""Sampled-data analysis of a discrete controller on the continuous table (ZOH + one-sample delay).

The loop the runtime runs: at tick k it reads the accelerations y[k], computes the force v[k]
and applies it from tick k+1 on, held constant by the amplifier (zero-order hold). With w[k] the
force held during [kT, (k+1)T):

    x[k+1] = Ad x[k] + Bd w[k]        (ZOH discretization of eq. 35, seed-notes item 1)
    y[k]   = C x[k] + D w[k]          (accelerations have feedthrough, eq. 36)
    w[k+1] = v[k]                     (one sample of computation delay)

Everything here is computed on that loop:

* closed-loop poles (eigenvalues of the loop's state matrix) and their spectral radius;
* gain and phase margin of each SISO loop, broken at one actuator with the other three loops
  closed (loop-at-a-time), and of each diagonal loop alone (the seed's design view, 6.2.2);
* a MIMO robustness figure: the smallest singular value of the return difference I + L(z)
  at the plant input over all frequencies, and the simultaneous gain/phase margins it implies;
* the closed-loop transmissibility 4 z_c / sum(d_i) (section 6.2.2) for equal floor motion
  d_i = d. For a floor motion d(t) = e^{j w t} the samples are exact,
  y[k] = (I - P_w(z) z^-1 K(z))^-1 G_yd(jw) with z = e^{j w T}, and the continuous heave's
  component at w (the fundamental; the hold adds images at w + 2 pi n / T) is
  z_c = G_zd(jw) + G_zu(jw) H_0(jw) z^-1 K(z) y, H_0 = (1 - e^{-j w T}) / (j w T).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Callable

import control
import numpy as np
from scipy import linalg, optimize

from avis.plant import TableParameters, base_response, db, force_response, state_space, transmissibility

#: Frequencies of the transmissibility figures the issue asks for [Hz].
REPORT_FREQS_HZ = (30.0, 100.0)


@dataclass(frozen=True)
class DiscretePlant:
    """The table's force-to-acceleration path discretized with a zero-order hold.

    Attributes
    ----------
    Ad, Bd, C, D : ndarray
        x[k+1] = Ad x[k] + Bd w[k], y[k] = C x[k] + D w[k]; w forces [N], y accelerations [m/s^2].
    rate_hz : float
    """

    Ad: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    D: np.ndarray
    rate_hz: float

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    def to_control(self) -> control.StateSpace:
        return control.ss(self.Ad, self.Bd, self.C, self.D, self.dt_s)


def discrete_plant(p: TableParameters, rate_hz: float) -> DiscretePlant:
    """ZOH discretization (control.c2d) of the force -> collocated acceleration model.

    The continuous model is the state space of eqs. (35)-(36) with the four collocated
    actuator accelerations as outputs; the zero-order hold is the amplifier holding each force
    for one sample (the module docstring's loop).

    Parameters
    ----------
    p : TableParameters
        The table at the payload's working point.
    rate_hz : float
        Loop rate [Hz]; the sample period is 1 / rate_hz.

    Returns
    -------
    DiscretePlant
        x[k+1] = Ad x[k] + Bd w[k], y[k] = C x[k] + D w[k]; forces [N] in, accelerations
        [m/s^2] out.
    """
    return zoh_plant(state_space(p).to_control("actuator_accel", ("u",)), rate_hz)


def zoh_plant(sys: control.StateSpace, rate_hz: float) -> DiscretePlant:
    """ZOH discretization of any continuous force [N] -> acceleration [m/s^2] model (4 x 4).

    For checking a controller against a richer plant than the design model (an identified
    model, a flexible plate, actuator dynamics), with ``analyze_loop(..., plant=...)``.

    Parameters
    ----------
    sys : control.StateSpace
        Continuous model, 4 force inputs [N] -> 4 collocated acceleration outputs [m/s^2].
    rate_hz : float
        Loop rate [Hz]; the hold lasts one sample, 1 / rate_hz.

    Returns
    -------
    DiscretePlant

    Raises
    ------
    ValueError
        If ``sys`` is not 4 x 4.
    """
    if sys.ninputs != 4 or sys.noutputs != 4:
        raise ValueError(f"plant must have 4 force inputs and 4 acceleration outputs, got {sys.ninputs}x{sys.noutputs}")
    sysd = control.c2d(sys, 1.0 / rate_hz, method="zoh")
    return DiscretePlant(np.asarray(sysd.A), np.asarray(sysd.B), np.asarray(sysd.C), np.asarray(sysd.D), rate_hz)


@dataclass(frozen=True)
class LoopMargins:
    """Classical margins of one SISO loop (negative-feedback convention).

    gain_margin_db is the smallest |20 log10 |L|| over the phase crossings (inf if none);
    phase_margin_deg the smallest over the gain crossings (inf if |L| never reaches 1).
    """

    gain_margin_db: float
    phase_crossover_hz: float
    phase_margin_deg: float
    gain_crossover_hz: float


@dataclass(frozen=True)
class LoopAnalysis:
    """Result of :func:`analyze_loop`. Frequencies in Hz, magnitudes in dB."""

    closed_loop_poles: np.ndarray
    spectral_radius: float
    stable: bool
    loop_at_a_time: tuple[LoopMargins, ...]
    diagonal: tuple[LoopMargins, ...]
    min_return_difference: float
    min_return_difference_hz: float
    freqs_hz: np.ndarray = field(repr=False)
    transmissibility: np.ndarray = field(repr=False)
    passive: np.ndarray = field(repr=False)
    rate_hz: float = 2000.0
    loop_gain: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 4), complex))
    noise_force_N_rms: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    sensor_noise_m_per_s2_rms: float = 1.0e-4

    @property
    def peak_db(self) -> float:
        return float(db(self.transmissibility).max())

    @property
    def peak_hz(self) -> float:
        return float(self.freqs_hz[int(np.argmax(np.abs(self.transmissibility)))])

    def at_db(self, f_hz: float) -> float:
        """Closed-loop transmissibility 4 z_c / sum(d_i) (6.2.2) at ``f_hz`` [dB].

        Parameters
        ----------
        f_hz : float
            Frequency [Hz], within :attr:`freqs_hz` (outside it the end value is returned).

        Returns
        -------
        float
            20 log10 |T(f)| [dB], interpolated linearly in log frequency on the grid.
        """
        return float(np.interp(np.log(f_hz), np.log(self.freqs_hz), db(self.transmissibility)))

    def passive_at_db(self, f_hz: float) -> float:
        """As :meth:`at_db`, for the passive table (the mounts alone, no control) [dB].

        Parameters
        ----------
        f_hz : float
            Frequency [Hz] (interpolated as in :meth:`at_db`).
        """
        return float(np.interp(np.log(f_hz), np.log(self.freqs_hz), db(self.passive)))

    @property
    def mimo_gain_margin_db(self) -> tuple[float, float]:
        """Simultaneous gain margins (down, up) [dB] all loops tolerate, from min sigma(I + L)."""
        a = self.min_return_difference
        up = -20 * np.log10(1 - a) if a < 1 else np.inf
        return (float(-20 * np.log10(1 + a)), float(up))

    @property
    def mimo_phase_margin_deg(self) -> float:
        """Simultaneous phase margin [deg] from min sigma(I + L): 2 asin(a / 2)."""
        return float(np.degrees(2 * np.arcsin(min(self.min_return_difference, 2.0) / 2)))

    def summary(self) -> dict:
        """JSON-able figures."""
        def m(x: LoopMargins) -> dict:
            return {"gain_margin_db": x.gain_margin_db, "phase_crossover_hz": x.phase_crossover_hz,
                    "phase_margin_deg": x.phase_margin_deg, "gain_crossover_hz": x.gain_crossover_hz}
        poles = self.closed_loop_poles
        return {
            "stable": self.stable,
            "spectral_radius": self.spectral_radius,
            "closed_loop_poles": {"re": poles.real, "im": poles.imag},
            "dominant_poles": dominant_poles(poles, self.rate_hz),
            "loop_at_a_time": [m(x) for x in self.loop_at_a_time],
            "diagonal_loops": [m(x) for x in self.diagonal],
            "mimo": {"min_return_difference": self.min_return_difference,
                     "at_hz": self.min_return_difference_hz,
                     "simultaneous_gain_margin_db": list(self.mimo_gain_margin_db),
                     "simultaneous_phase_margin_deg": self.mimo_phase_margin_deg},
            "sensor_noise": {"accel_m_per_s2_rms": self.sensor_noise_m_per_s2_rms,
                             "force_N_rms": self.noise_force_N_rms},
            "transmissibility": {
                "peak_db": self.peak_db, "peak_hz": self.peak_hz,
                **{f"at_{int(f)}hz_db": self.at_db(f) for f in REPORT_FREQS_HZ},
                "passive_peak_db": float(db(self.passive).max()),
                **{f"passive_at_{int(f)}hz_db": self.passive_at_db(f) for f in REPORT_FREQS_HZ},
            },
        }


def dominant_poles(poles: np.ndarray, rate_hz: float, n: int = 6) -> list[dict]:
    """The ``n`` closed-loop poles nearest the unit circle, as continuous-time equivalents.

    s = ln(z) / T gives natural frequency |s| / 2 pi [Hz] and damping ratio -Re(s) / |s|;
    only one of each conjugate pair is listed.
    """
    T = 1.0 / rate_hz
    z = np.asarray(poles)
    z = z[(z.imag >= 0) & (np.abs(z) > 1e-9)]
    z = z[np.argsort(-np.abs(z))][:n]
    out = []
    for zi in z:
        s = np.log(zi) / T
        wn = abs(s)
        out.append({"abs_z": float(abs(zi)), "natural_hz": float(wn / (2 * np.pi)),
                    "damping": float(-s.real / wn) if wn > 0 else 1.0})
    return out


def default_freqs_hz(rate_hz: float, n: int = 1500) -> np.ndarray:
    """Log grid from 0.01 Hz (below any leak corner, so no low gain crossing is missed) to just
    below Nyquist."""
    return np.logspace(-2, np.log10(0.499 * rate_hz), n)


def _freq_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, z: np.ndarray) -> np.ndarray:
    """C (zI - A)^-1 B + D at each z, shape (nz, ny, nu); one batched solve."""
    n = A.shape[0]
    if n == 0:
        return np.broadcast_to(D, (len(z),) + D.shape).astype(complex)
    M = z[:, None, None] * np.eye(n) - A
    X = np.linalg.solve(M, np.broadcast_to(B, (len(z),) + B.shape).astype(complex))
    return C @ X + D


def sensor_noise_force_rms(plant: DiscretePlant, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                           noise_m_per_s2_rms: float) -> np.ndarray:
    """RMS force [N] per actuator that white sensor noise of this rms per sample causes.

    Stationary covariance of the sampled loop driven by independent noise on the four
    readings (discrete Lyapunov equation); what the amplifiers must pass even on a still floor.
    Inf if the loop is unstable.
    """
    Acl = closed_loop_matrix(plant, A, B, C, D)
    if np.max(np.abs(np.linalg.eigvals(Acl))) >= 1.0:
        return np.full(4, np.inf)
    n, nk = plant.Ad.shape[0], A.shape[0]
    Bn = np.vstack([np.zeros((n, 4)), D, B])                    # noise enters like the readings
    Cv = np.hstack([D @ plant.C, D @ plant.D, C])                # v = C s + D (C_p x + D_p w + noise)
    with warnings.catch_warnings():
        # Poles very near the unit circle make the covariance large and scipy say so; the
        # figure is then large, which is the information.
        warnings.simplefilter("ignore", RuntimeWarning)
        P = linalg.solve_discrete_lyapunov(Acl, Bn @ Bn.T)
    var = np.diag(Cv @ P @ Cv.T + D @ D.T) * noise_m_per_s2_rms**2
    return np.sqrt(np.maximum(var, 0.0))


def closed_loop_matrix(plant: DiscretePlant, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> np.ndarray:
    """State matrix of the sampled loop, state [x; w; s] (plant, held force, controller)."""
    n, nk = plant.Ad.shape[0], A.shape[0]
    Cp, Dp = plant.C, plant.D
    top = np.hstack([plant.Ad, plant.Bd, np.zeros((n, nk))])
    mid = np.hstack([D @ Cp, D @ Dp, C])
    bot = np.hstack([B @ Cp, B @ Dp, A])
    return np.vstack([top, mid, bot])


def _input_loop(plant: DiscretePlant, A, B, C, D) -> tuple[np.ndarray, ...]:
    """State space of M(z) = z^-1 K(z) P_w(z): the loop broken at the plant input.

    Input: the force w held during a sample; output: the force the controller has ready for
    the next sample (the one-sample delay register r). Closing w = r (positive feedback)
    gives :func:`closed_loop_matrix`. State [x; s; r].
    """
    n, nk = plant.Ad.shape[0], A.shape[0]
    Ab = np.block([[plant.Ad, np.zeros((n, nk)), np.zeros((n, 4))],
                   [B @ plant.C, A, np.zeros((nk, 4))],
                   [D @ plant.C, C, np.zeros((4, 4))]])
    Bb = np.vstack([plant.Bd, B @ plant.D, D @ plant.D])
    Cb = np.hstack([np.zeros((4, n)), np.zeros((4, nk)), np.eye(4)])
    return Ab, Bb, Cb, np.zeros((4, 4))


def siso_margins(L: Callable[[np.ndarray], np.ndarray], freqs_hz: np.ndarray,
                 L_grid: np.ndarray | None = None) -> LoopMargins:
    """Margins of a SISO loop transfer L(f) (negative feedback) by crossing search + brentq.

    Parameters
    ----------
    L : callable
        f [Hz] (array) -> complex loop transfer, used to refine each crossing.
    freqs_hz : ndarray
        Grid on which crossings are bracketed.
    L_grid : ndarray, optional
        L on ``freqs_hz`` if already computed.
    """
    f = np.asarray(freqs_hz, dtype=float)
    Lf = L(f) if L_grid is None else L_grid
    mag = np.abs(Lf)
    gm, f_pc, pm, f_gc = np.inf, np.nan, np.inf, np.nan
    # Gain crossings |L| = 1.
    lm = np.log(np.maximum(mag, 1e-300))
    for i in np.nonzero(np.sign(lm[:-1]) * np.sign(lm[1:]) < 0)[0]:
        fc = optimize.brentq(lambda x: np.log(np.abs(L(np.array([x]))[0])), f[i], f[i + 1], xtol=1e-9)
        ang = np.degrees(np.angle(L(np.array([fc]))[0]))
        pm_here = 180.0 - abs(ang)
        if pm_here < pm:
            pm, f_gc = pm_here, fc
    # Phase crossings: Im L = 0 with Re L < 0.
    im = Lf.imag
    for i in np.nonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0)[0]:
        if Lf.real[i] >= 0 and Lf.real[i + 1] >= 0:
            continue
        fp = optimize.brentq(lambda x: L(np.array([x]))[0].imag, f[i], f[i + 1], xtol=1e-9)
        val = L(np.array([fp]))[0]
        if val.real >= 0:
            continue
        gm_here = abs(20 * np.log10(abs(val.real)))
        if gm_here < gm:
            gm, f_pc = gm_here, fp
    return LoopMargins(float(gm), float(f_pc), float(pm), float(f_gc))


def analyze_loop(p: TableParameters, rate_hz: float, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                 freqs_hz: np.ndarray | None = None, plant: DiscretePlant | None = None,
                 sensor_noise_m_per_s2_rms: float = 1.0e-4) -> LoopAnalysis:
    """Analyse a discrete controller s+ = A s + B y, v = C s + D y on the sampled table loop.

    Parameters
    ----------
    p : TableParameters
        The plant (the payload's working point).
    rate_hz : float
        Loop rate [Hz]; the controller matrices must be for this rate.
    A, B, C, D : ndarray
        Controller from accelerations [m/s^2] to forces [N] (the step object's matrices).
    freqs_hz : ndarray, optional
        Grid for margins and transmissibility (default :func:`default_freqs_hz`).
    plant : DiscretePlant, optional
        The loop's plant for poles and margins (default: ``p``'s ZOH model). The
        transmissibility is always that of the rigid table ``p``.
    sensor_noise_m_per_s2_rms : float
        Accelerometer noise per sample for the force-noise figure.
    """
    A, B, C, D = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (A, B, C, D))
    if A.size == 0:
        A, B, C = np.zeros((0, 0)), np.zeros((0, 4)), np.zeros((4, 0))
    plant = plant or discrete_plant(p, rate_hz)
    f = default_freqs_hz(rate_hz) if freqs_hz is None else np.asarray(freqs_hz, dtype=float)
    T = 1.0 / rate_hz
    Acl = closed_loop_matrix(plant, A, B, C, D)
    poles = np.linalg.eigvals(Acl)
    rho = float(np.max(np.abs(poles)))

    # Loop broken at the plant input: v = M(z) w with M = K P_w z^-1 (positive feedback).
    Ab, Bb, Cb, Db = _input_loop(plant, A, B, C, D)

    def M_of(fz: np.ndarray) -> np.ndarray:
        return _freq_response(Ab, Bb, Cb, Db, np.exp(2j * np.pi * np.asarray(fz) * T))

    Mf = M_of(f)
    L_lat = np.column_stack([_loop_at_a_time(Mf, i) for i in range(4)])
    def loop_at(i: int) -> Callable[[np.ndarray], np.ndarray]:
        return lambda fz: _loop_at_a_time(M_of(fz), i)

    def diag_at(i: int) -> Callable[[np.ndarray], np.ndarray]:
        return lambda fz: -M_of(fz)[:, i, i]

    lat = tuple(siso_margins(loop_at(i), f, L_lat[:, i]) for i in range(4))
    diag = tuple(siso_margins(diag_at(i), f, -Mf[:, i, i]) for i in range(4))
    sv = np.linalg.svd(np.eye(4) - Mf, compute_uv=False)[:, -1]  # I + L with L = -M
    k = int(np.argmin(sv))

    # Transmissibility for equal floor motion under the four springs (fundamental harmonic).
    w = 2 * np.pi * f
    zf = np.exp(1j * w * T)
    ones = np.ones(4)
    G_yd = base_response(p, f, "actuator_accel") @ ones          # (nf, 4)
    G_zd = transmissibility(p, f)                                  # (nf,)
    G_zu = force_response(p, f, "generalized_disp")[:, 0, :]      # (nf, 4)
    Pw = _freq_response(plant.Ad, plant.Bd, plant.C, plant.D, zf)  # (nf, 4, 4)
    Kz = _freq_response(A, B, C, D, zf)                            # (nf, 4, 4)
    KPd = Kz / zf[:, None, None]                                   # controller then delay
    S = np.eye(4) - Pw @ KPd
    Y = np.linalg.solve(S, G_yd[:, :, None])[:, :, 0]
    W = (KPd @ Y[:, :, None])[:, :, 0]
    H0 = (1 - np.exp(-1j * w * T)) / (1j * w * T)
    Tcl = G_zd + np.einsum("fi,fi->f", G_zu, W) * H0
    noise = sensor_noise_force_rms(plant, A, B, C, D, sensor_noise_m_per_s2_rms)
    return LoopAnalysis(poles, rho, rho < 1.0, lat, diag, float(sv[k]), float(f[k]), f, Tcl, G_zd, rate_hz, L_lat,
                        noise, sensor_noise_m_per_s2_rms)


def _loop_at_a_time(M: np.ndarray, i: int) -> np.ndarray:
    """L_i = -(M_ii + M_io (I - M_oo)^-1 M_oi): loop i broken, the others closed (w_o = v_o)."""
    o = [j for j in range(4) if j != i]
    Mii = M[:, i, i]
    Mio = M[:, i, o]
    Moi = M[:, o, i]
    Moo = M[:, o][:, :, o]
    X = np.linalg.solve(np.eye(3) - Moo, Moi[:, :, None])[:, :, 0]
    return -(Mii + np.einsum("fj,fj->f", Mio, X))


def analyze_controller(p: TableParameters, ctrl, freqs_hz: np.ndarray | None = None) -> LoopAnalysis:
    """Analyse a step object on the plant ``p`` at the rate it was designed for.

    For a payload swap: check that a controller (the one designed for the new payload, or the
    one running now) is stable with margins on the new plant before the loop may run it.
    A :class:`~avis.controllers.step.PassiveController` gives the passive table. The loop
    analysed is the sampled one of the module docstring: ZOH plant plus one sample of
    computation delay (:func:`analyze_loop`).

    Parameters
    ----------
    p : TableParameters
        The plant to check against (the new payload's working point).
    ctrl : StepController or PassiveController
        The step object: its ``rate_hz`` and fused matrices ``A, B, C, D`` are read (an
        object with no states and no ``A`` counts as zero force).
    freqs_hz : ndarray, optional
        Grid for margins and transmissibility (default :func:`default_freqs_hz`).

    Returns
    -------
    LoopAnalysis
    """
    if getattr(ctrl, "n_states", 0) == 0 and not hasattr(ctrl, "A"):
        z = np.zeros((0, 0))
        return analyze_loop(p, ctrl.rate_hz, z, np.zeros((0, 4)), np.zeros((4, 0)), np.zeros((4, 4)), freqs_hz)
    return analyze_loop(p, ctrl.rate_hz, ctrl.A, ctrl.B, ctrl.C, ctrl.D, freqs_hz)
