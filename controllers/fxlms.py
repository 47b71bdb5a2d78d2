"""Adaptive floor feedforward: filtered-x normalized LMS on a low-frequency basis, per rigid-body mode.

The model-based feedforward (avis.controllers.feedforward) computes the force that cancels the
floor's spring and damper forces from the payload's k, ka, Da and geometry. This variant learns
those gains online from zero, from the plate's own residual acceleration, so a wrong or drifting
model (a payload on softer mounts, a mount that aged) is corrected while the table runs.

Reference basis (why not a plain FIR): the floor forces the plate through its displacement and
velocity, d and d', from ~1 Hz up; an FIR on the raw acceleration at 2 kHz would need thousands
of taps to integrate twice. The references are the floor's modal displacement and velocity,
d_m and d'_m (m = heave, tilt x, tilt y, from the four floor readings by the least-squares
rigid fit at the spring points), from the same drift-free double integration as the model
feedforward. The adaptive filter is the linear combiner g_m = w_md d_m + w_mv d'_m of these,
the generalized force on mode m, applied as u = Fu^+ g (seed eq. 24).

Filtered-x: the error is the plate's modal acceleration e = T_a^+ y; the secondary path from the
generalized force g_m to e_m is the sampled closed loop with the feedback controller running
(one sample of delay, ZOH; :func:`secondary_path`), approximated by its diagonal (exact for a
centred payload, whose modes do not couple). Each reference is filtered through it, and since
each path is SISO, S_mm (F r) = F (S_mm q_m): the four floor readings are filtered once. The
gradient is taken in the band the cancellation is for (the same band-pass H on the filtered
references and on the error), and the step is Newton-normalized per mode by the running
covariance R_m of its two filtered references (displacement and velocity references differ by
~(2 pi f)^2 in power and are correlated after the filters: one normalized step for both leaves
the stiffness weight ~1000x slower or makes it overshoot), with leakage:

    w_m <- (1 - mu lambda) w_m - mu R_m^-1 <e_m x'_m>        (mu = step, lambda = leakage)

accumulated over 20 ticks (the 2 x 2 solves then cost ~1 us a tick). Adaptation waits three
power time constants after a start, until R is known.

The references, the filtered references and the error are one fused state-space product per
tick (138 states for the default payload); nothing is allocated on the hot path except the
solve every 20 ticks.
"""
from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from avis.plant import TableParameters, actuator_points_m
from avis.plant.geometry import N_CHANNELS, sensor_to_generalized, spring_points_m
from avis.plant.model import build_matrices

from avis.controllers.feedforward import PICK_D, PICK_V, FeedforwardSpec, cancelling_matrices, floor_integrator
from avis.controllers.sampled import closed_loop_matrix, discrete_plant
from avis.controllers.spec import DesignError
from avis.controllers.step import StepController

N_MODES = 3


@dataclass(frozen=True)
class FxlmsSpec:
    """Adaptation settings.

    Attributes
    ----------
    step : float
        Normalized step size mu (per tick; 0 < mu < 1).
    leakage : float
        Leakage lambda: without error the weights decay by mu lambda per tick.
    power_time_s : float
        Time constant of the filtered references' running covariance [s].
    regularization : float
        Added to the covariance's diagonal, relative to its trace (keeps the Newton step bounded
        when a reference is quiet or the two are nearly collinear).
    prefilter : FeedforwardSpec
        Corners of the double integration (the model feedforward's).
    """

    step: float = 1.0e-4
    leakage: float = 1.0e-4
    power_time_s: float = 2.0
    regularization: float = 1.0e-3
    prefilter: FeedforwardSpec = FeedforwardSpec()
    band_hz: tuple[float, float] = (0.7, 30.0)

    def __post_init__(self) -> None:
        if not 0 < self.step < 1:
            raise DesignError(f"must be in (0, 1), got {self.step!r}", "controllers.fxlms.step")
        if not 0 <= self.leakage < 1:
            raise DesignError(f"must be in [0, 1), got {self.leakage!r}", "controllers.fxlms.leakage")
        if not self.power_time_s > 0:
            raise DesignError(f"must be > 0, got {self.power_time_s!r}", "controllers.fxlms.power_time_s")
        if not self.regularization > 0:
            raise DesignError(f"must be > 0, got {self.regularization!r}", "controllers.fxlms.regularization")


def modal_maps(p: TableParameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(floor readings -> floor modal motion at the springs, plate readings -> plate modal motion,
    generalized force -> actuator forces), shapes (3, 4), (3, 4), (4, 3)."""
    Ts = sensor_to_generalized(spring_points_m(p.L1_m, p.L2_m))
    Ta = sensor_to_generalized(actuator_points_m(p.L1_m, p.L2_m, p.a_m))
    return Ts, Ta, np.linalg.pinv(build_matrices(p).Fu)


def secondary_path(p: TableParameters, rate_hz: float, fb: StepController | None) -> control.StateSpace:
    """Sampled closed loop from an added generalized force g (3) to the plate's modal accelerations
    T_a^+ y (3), with the feedback ``fb`` running (None: the passive table)."""
    plant = discrete_plant(p, rate_hz)
    if fb is None:
        A, B, C, D = np.zeros((0, 0)), np.zeros((0, 4)), np.zeros((4, 0)), np.zeros((4, 4))
    else:
        A, B, C, D = fb.A, fb.B, fb.C, fb.D
    Acl = closed_loop_matrix(plant, A, B, C, D)  # state [x; w; s]
    n, nk = plant.Ad.shape[0], A.shape[0]
    _, Ta, Fu_pinv = modal_maps(p)
    Bext = np.vstack([np.zeros((n, 4)), np.eye(4), np.zeros((nk, 4))]) @ Fu_pinv  # g joins the held force
    Cy = np.hstack([plant.C, plant.D, np.zeros((4, nk))])
    return control.ss(Acl, Bext, Ta @ Cy, np.zeros((N_MODES, N_MODES)), 1.0 / rate_hz)


def _butter_bandpass(lo_hz: float, hi_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Second-order Butterworth band-pass (continuous), numerator and denominator."""
    import scipy.signal

    return scipy.signal.butter(1, [2 * np.pi * lo_hz, 2 * np.pi * hi_hz], btype="bandpass", analog=True)


class FxlmsFeedforward:
    """The adaptive floor feedforward, stepped once per tick with the floor and plate readings.

    Parameters
    ----------
    p : TableParameters
        Geometry and the secondary-path model.
    rate_hz : float
    fb : StepController or None
        The feedback controller that runs beside it (part of the secondary path).
    spec : FxlmsSpec

    Notes
    -----
    ``step`` returns the same preallocated array every call. The weights start at zero;
    :attr:`weights` holds them, shape (3, 2): per mode, [displacement, velocity] [N/m, N s/m]
    of generalized force (N m/rad ... for the tilts).
    """

    #: Reference power (relative to the strongest mode's) below which a mode is not adapted.
    QUIET_MODE = 1.0e-3

    def __init__(self, p: TableParameters, rate_hz: float, fb: StepController | None,
                 spec: FxlmsSpec = FxlmsSpec()) -> None:
        self.name = "fxlms"
        self.rate_hz = float(rate_hz)
        self.spec = spec
        T = 1.0 / rate_hz
        Ts, Ta, Fu_pinv = modal_maps(p)
        self._Ta, self._Fu_pinv = Ta, Fu_pinv
        # Prefilter per mode: b_m -> [d_m, d'_m] (the model feedforward's integration, no delay).
        ps = spec.prefilter
        a, b = floor_integrator(ps)
        pre = control.ss(a, b, np.vstack([PICK_D, PICK_V]), np.zeros((2, 1)))
        pre_d = control.c2d(pre, T, method=ps.discretization)
        S = secondary_path(p, rate_hz, fb)
        # The gradient is taken in the band the cancellation is for: the same band-pass on the
        # filtered references and on the error (so its direction is unchanged) removes the
        # power near the integration's corners, where the closed loop's slow dynamics (the
        # feedback's leak) would make the adaptation's effective delay seconds long.
        lo, hi = spec.band_hz
        bp = control.ss(control.c2d(control.tf(*_butter_bandpass(lo, hi)), T, method="tustin"), method="scipy")
        blocks = []
        for m in range(N_MODES):
            Smm = S[m, m]
            # r_m = F q_m and x'_m = H F S_mm q_m, q_m the floor's modal acceleration.
            blocks.append(control.append(pre_d, control.series(Smm, pre_d, control.append(bp, bp))))
        for m in range(N_MODES):
            blocks.append(control.ss(bp))  # e_m = H (T_a^+ y)_m
        sysall = control.append(*blocks)
        # Where each mode's reference prefilter sits in the state (its block's first states),
        # for handing over the model feedforward's floor estimate.
        offsets = np.cumsum([0] + [b.nstates for b in blocks])
        self._pre_states = [slice(int(offsets[m]), int(offsets[m]) + pre_d.nstates) for m in range(N_MODES)]
        self._Ts = Ts
        Bq = np.zeros((2 * N_MODES + N_MODES, 2 * N_CHANNELS))
        for m in range(N_MODES):
            Bq[2 * m, :4] = Ts[m]
            Bq[2 * m + 1, :4] = Ts[m]
            Bq[2 * N_MODES + m, 4:] = Ta[m]
        A_, B_, C_, D_ = (np.asarray(x) for x in (sysall.A, sysall.B, sysall.C, sysall.D))
        B_, D_ = B_ @ Bq, D_ @ Bq
        self.n_states = A_.shape[0]
        self._M = np.ascontiguousarray(np.block([[A_, B_], [C_, D_]]))
        n, no = self.n_states, C_.shape[0]
        self._z = np.zeros(n + 2 * N_CHANNELS)    # [s; b; y]
        self._zn = np.zeros(n + no)               # [s+; outputs]
        self._outs = self._zn[n:n + 4 * N_MODES].reshape(N_MODES, 4)  # per mode: r_d, r_v, x'_d, x'_v
        self._ef = self._zn[n + 4 * N_MODES:]     # the band-passed modal error
        self._n = n
        self.weights = np.zeros((N_MODES, 2))
        self._cov = np.zeros((N_MODES, 2, 2))
        self._cov_now = np.zeros((N_MODES, 2, 2))
        self._acc = np.zeros((N_MODES, 2))
        self._nacc = 0
        self._every = 20  # ticks per weight update (the solve costs more than a tick should)
        self._beta = float(np.exp(-T / spec.power_time_s))
        self._e = np.zeros(N_MODES)
        self._g = np.zeros(N_MODES)
        self._grad = np.zeros((N_MODES, 2))
        self._out = np.zeros(N_CHANNELS)
        self.adapting = True
        self._warm = 0
        self.reset()
        self._model_weights = self._ideal(p)

    def _ideal(self, p: TableParameters) -> np.ndarray:
        """The weights the model feedforward implies (for the report and the tests), shape (3, 2)."""
        Kd, Kdd = cancelling_matrices(p)
        Ts = sensor_to_generalized(spring_points_m(p.L1_m, p.L2_m))
        Fu = build_matrices(p).Fu
        # generalized force per unit modal floor motion: Fu u = -(Fd d + Fdd d'), d = T_s q
        T_s = np.linalg.pinv(Ts)
        return np.column_stack([np.diag(Fu @ Kd @ T_s), np.diag(Fu @ Kdd @ T_s)])

    @property
    def model_weights(self) -> np.ndarray:
        """The diagonal of the model's cancelling gains, shape (3, 2): what the weights should reach."""
        return self._model_weights.copy()

    # -- hot path ------------------------------------------------------------------------------
    def step(self, base_accel_m_per_s2: np.ndarray, accel_m_per_s2: np.ndarray | None = None) -> np.ndarray:
        """One tick: the floor readings in, the feedforward forces [N] out; with the plate
        readings ``accel_m_per_s2`` the weights adapt on this tick's error first."""
        n = self._n
        z, zn = self._z, self._zn
        z[n:n + N_CHANNELS] = base_accel_m_per_s2
        if accel_m_per_s2 is not None:
            z[n + N_CHANNELS:] = accel_m_per_s2
        np.dot(self._M, z, out=zn)
        z[:n] = zn[:n]
        o = self._outs
        xf = o[:, 2:]
        # running covariance of each mode's two filtered references (also while not adapting)
        np.einsum("mi,mj->mij", xf, xf, out=self._cov_now)
        self._cov *= self._beta
        self._cov_now *= 1.0 - self._beta
        self._cov += self._cov_now
        if self._warm > 0:
            self._warm -= 1  # the covariance and the filtered references are still settling
        elif accel_m_per_s2 is not None and self.adapting:
            sp = self.spec
            np.multiply(xf, self._ef[:, None], out=self._grad)
            self._acc += self._grad
            self._nacc += 1
            if self._nacc == self._every:
                # Newton-normalized step on the accumulated gradient: R^-1 g per mode, R the
                # references' covariance (regularized): displacement and velocity references
                # differ ~(2 pi f)^2 in power and are correlated after the filters.
                tr = np.trace(self._cov, axis1=1, axis2=2)
                R = self._cov + (sp.regularization * tr[:, None, None] + 1e-300) * np.eye(2)
                step = np.linalg.solve(R, (self._acc / self._nacc)[:, :, None])[:, :, 0]
                # A mode whose filtered references are 30 dB weaker than the strongest mode's
                # sees sensor noise, not floor motion (a floor moving all mounts alike has no
                # tilt): it is not adapted, or its weights would random-walk up.
                step[tr < self.QUIET_MODE * float(tr.max())] = 0.0
                w = self.weights
                w *= (1.0 - sp.step * sp.leakage) ** self._nacc
                w -= sp.step * self._nacc * step
                self._acc[:] = 0.0
                self._nacc = 0
        np.einsum("mj,mj->m", self.weights, o[:, :2], out=self._g)
        np.dot(self._Fu_pinv, self._g, out=self._out)
        return self._out

    def hold_adaptation(self, ticks: int) -> None:
        """Do not adapt for at least ``ticks`` more ticks (the references are still settling)."""
        self._warm = max(self._warm, int(ticks))

    def take_floor_estimate(self, model_state: np.ndarray) -> None:
        """Start the reference prefilters from the model feedforward's state (per floor channel,
        [h1, h2, d, d'] each, the same discretized filter): modal states are the rigid fit of the
        channels' (the filter is linear and the same on every channel). The filtered references
        start from rest; their transient only perturbs the gradient for a moment."""
        per_channel = np.asarray(model_state, dtype=float).reshape(N_CHANNELS, -1)
        modal = self._Ts @ per_channel
        n = self._n
        for m, sl in enumerate(self._pre_states):
            self._z[:n][sl] = modal[m]

    def applied(self, force_N: np.ndarray) -> None:
        """Feedforward: nothing to wind up."""

    def reset(self) -> None:
        """Filters at rest; the weights are kept (what was learnt stays learnt). Adaptation waits
        three power time constants (the references' covariance must be known to normalize)."""
        self._z[:] = 0.0
        self._zn[:] = 0.0
        self._out[:] = 0.0
        self._cov[:] = 0.0
        self._acc[:] = 0.0
        self._nacc = 0
        self._warm = int(round(3 * self.spec.power_time_s * self.rate_hz))

    def reset_weights(self) -> None:
        """Forget what was learnt: the weights to zero."""
        self.weights[:] = 0.0
