"""Model-based floor feedforward: the force that cancels what the floor motion pushes into the plate.

The floor moves the plate only through the mounts: in M q'' + D q' + K q = Fu u + Fd d + Fdd d'
(seed eq. 20) the floor displacement d and velocity d' under the springs enter as the spring
and damper forces Fd d + Fdd d' (eqs. 25-26). Actuator forces

    u_ff = -Fu^+ (Fd d + Fdd d')                          (Fu^+ the pseudo-inverse of eq. 24)

cancel that generalized force exactly (Fu has full row rank), so with u = u_fb + u_ff the
floor has no path left to the plate and the feedback sees nothing to correct.

The floor sensors read acceleration b = d''. The displacement and velocity come from a double
integration made causal and drift-free by high-passes far below the band: per channel

    d = H(s) b / s^2,   H(s) = s^2 / (s + w1)^2 * s^2 / (s^2 + 2 zeta wc s + wc^2)

(a second-order DC blocker and a second-order high-pass, so the integrated displacement stays
bounded). The DC blocker is second order because a real floor sensor drifts: for a reading
ramp b = r t (1/s^2) the final value of d is lim s H r / s^4, which is r / (w1 wc^2) with a
first-order blocker (~3 mm for 1e-4 m/s^2/s at 0.05 Hz corners, ~50 N through the mounts'
stiffness) and zero with a second-order one; an offset (1/s) gives zero either way. The price
is the blocker's second pole: about w1 / w more phase lead, 2.9 deg at 1 Hz, 1.4 deg at 2 Hz
(0.05 Hz corner). Below the corners the feedforward fades out; at f >> fc its relative error
is about (2 w1 + 2 zeta wc) / w.

The corners are 0.1 Hz by default, not lower, because of the floor sensors' bias random walk
(rms change sigma sqrt(t), one-sided PSD 2 sigma^2 / w^2 of the reading): through d = H b / s^2
the displacement's spectrum is 2 sigma^2 |H|^2 / w^6, which rises as w^2 below the corners
(|H| ~ w^4 / (w1^2 wc^2)) and falls as w^-6 above them, so its variance is set at the corners
and scales as sigma^2 / wc^5: the force's rms goes as wc^-2.5. For sigma = 1e-4 m/s^2/sqrt(s)
(a good MEMS sensor) :func:`random_walk_force_rms` gives 5.7 N rms per actuator at 0.05 Hz
corners (with the feedback's own ~5 N drift force, the 20 N actuators saturate within ~100 s),
1.0 N at 0.1 Hz and 0.37 N at 0.15 Hz. The price of 0.1 Hz: the filter's phase lead against
the ideal double integral, about (2 w1 + 2 zeta wc) / w rad, is 19.5 deg at 1 Hz and 9.7 deg at
2 Hz (9.7 and 4.9 deg at 0.05 Hz), which alone caps the cancellation at -9.5 dB at 1 Hz and
-15.4 dB at 2 Hz (-15.4 / -21.4 dB at 0.05 Hz; docs/controllers.md).

The loop adds delay between the floor sample and the force acting on the plate (one sample of
computation, half a sample of zero-order hold, the converter's averaging). The filter
compensates it exactly for the filter's own dynamics: its output reads the state predicted
``delay_s`` ahead, C e^(A tau) x + C int_0^tau e^(A s) ds B b (the input held).

The filter is discretized with python-control (``c2d``, Tustin by default) and realized as a
:class:`~avis.controllers.step.StepController` (one fused matrix product per tick, no
allocation), fed with the four floor accelerations instead of the plate's.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import control
import numpy as np
from scipy import linalg

from avis.config.schema import Section
from avis.config.schema_controllers import controllers_values, opt, register_section
from avis.plant import TableParameters, base_response, force_response, transmissibility
from avis.plant.geometry import N_CHANNELS
from avis.plant.model import build_matrices

from avis.controllers.sampled import DiscretePlant, _freq_response, discrete_plant
from avis.controllers.spec import DesignError
from avis.controllers.step import StepController


#: The payload's ``controllers.feedforward`` section (registered with the controllers' schema).
SCHEMA = Section(
    {
        # 0.1 Hz: the floor sensors' bias random walk reaches the force through the double
        # integration with an rms that scales as corner^-2.5 (this module's docstring): 5.7 N
        # per actuator at 0.05 Hz (saturates with the feedback's drift force), 1.0 N at 0.1 Hz,
        # for 1e-4 m/s^2/sqrt(s); lower corners cancel better near 1-2 Hz.
        "dc_block_hz": opt("float", "corner (double pole) of the second-order DC blocker on each floor reading, so "
                           "a sensor offset or drift makes no lasting force [Hz]", 0.1, gt=0),
        "highpass_hz": opt("float", "corner of the second-order high-pass that keeps the double integration of the "
                           "floor acceleration bounded [Hz]", 0.1, gt=0),
        "highpass_damping": opt("float", "damping ratio of that high-pass", 0.7, gt=0, le=2),
        "delay_samples": opt("float", "loop delay from the floor sample to the force on the plate that the "
                             "feedforward predicts over [samples]", 1.0, ge=0, le=4),
        "floor_sensor_gains": opt("float_list", "calibration of floor sensors 1..4 (reading / true acceleration); "
                                  "the feedforward divides by it", [1.0, 1.0, 1.0, 1.0], length=4),
        "gain": opt("float", "scale of the feedforward force (1: full cancellation of the floor's spring and damper "
                    "forces)", 1.0, ge=0, le=2),
        "discretization": opt("str", "tustin or zoh", "tustin", choices=("tustin", "zoh")),
    },
    required=False,
)
register_section("feedforward", SCHEMA)


@dataclass(frozen=True)
class FeedforwardSpec:
    """How the floor feedforward is built.

    Attributes
    ----------
    dc_block_hz : float
        Corner (double pole) of the second-order DC blocker on each floor reading [Hz] (sensor
        offset and drift).
    highpass_hz : float
        Corner of the second-order high-pass of the double integration [Hz].
    highpass_damping : float
        Its damping ratio.
    delay_samples : float
        Delay from the floor sample to the force on the plate the output predicts over [samples].
    floor_sensor_gains : tuple of float
        Calibration of each floor sensor (reading / true acceleration); readings are divided by it.
    gain : float
        Overall scale of the feedforward force (1: full cancellation).
    discretization : str
        ``tustin`` or ``zoh`` (python-control ``c2d``).
    """

    dc_block_hz: float = 0.1
    highpass_hz: float = 0.1
    highpass_damping: float = 0.7
    delay_samples: float = 1.0
    floor_sensor_gains: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    gain: float = 1.0
    discretization: str = "tustin"

    def __post_init__(self) -> None:
        for key in ("dc_block_hz", "highpass_hz", "highpass_damping"):
            if not getattr(self, key) > 0:
                raise DesignError(f"must be > 0, got {getattr(self, key)!r}", f"controllers.feedforward.{key}")
        if not 0 <= self.delay_samples <= 4:
            raise DesignError(f"must be in 0..4, got {self.delay_samples!r}", "controllers.feedforward.delay_samples")
        gains = tuple(float(g) for g in self.floor_sensor_gains)
        if len(gains) != N_CHANNELS or not all(np.isfinite(gains)) or min(gains) <= 0:
            raise DesignError(f"must be four positive numbers, got {self.floor_sensor_gains!r}",
                              "controllers.feedforward.floor_sensor_gains")
        object.__setattr__(self, "floor_sensor_gains", gains)
        if not 0 <= self.gain <= 2:
            raise DesignError(f"must be in 0..2, got {self.gain!r}", "controllers.feedforward.gain")
        if self.discretization not in ("tustin", "zoh"):
            raise DesignError(f"must be tustin or zoh, got {self.discretization!r}",
                              "controllers.feedforward.discretization")


def feedforward_spec(cfg: Any) -> FeedforwardSpec:
    """The ``controllers.feedforward`` section of a validated payload (defaults where absent)."""
    raw = dict(controllers_values(cfg).get("feedforward") or {})
    raw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in raw.items() if v is not None}
    try:
        return FeedforwardSpec(**raw)
    except DesignError as exc:
        where = cfg.where(exc.key) if hasattr(cfg, "where") and exc.key else None
        raise DesignError(exc.reason, exc.key, where) from None


def cancelling_matrices(p: TableParameters) -> tuple[np.ndarray, np.ndarray]:
    """(-Fu^+ Fd, -Fu^+ Fdd): floor displacement / velocity under the springs -> actuator forces."""
    m = build_matrices(p)
    Fu_pinv = np.linalg.pinv(m.Fu)
    return -Fu_pinv @ m.Fd, -Fu_pinv @ m.Fdd


def floor_integrator(spec: FeedforwardSpec) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) of one channel's integration b -> [h1, h2, d, d'] (module docstring, H(s) / s^2).

    h1 = b / (s + w1) and h2 = b / (s + w1)^2 are the DC blocker's states, its output
    b_hp = b - 2 w1 h1 + w1^2 h2 = s^2 / (s + w1)^2 b, and d'' = b_hp - 2 zeta wc d' - wc^2 d.
    Shared with the adaptive feedforward's prefilter (avis.controllers.fxlms), whose state is
    started from this one's.
    """
    w1 = 2 * np.pi * spec.dc_block_hz
    wc = 2 * np.pi * spec.highpass_hz
    z = spec.highpass_damping
    a = np.array([[-w1, 0.0, 0.0, 0.0],
                  [1.0, -w1, 0.0, 0.0],
                  [0.0, 0.0, 0.0, 1.0],
                  [-2 * w1, w1**2, -wc**2, -2 * z * wc]])
    b = np.array([[1.0], [0.0], [0.0], [1.0]])
    return a, b


#: Per channel, the rows of the displacement d and velocity d' in :func:`floor_integrator`'s state.
PICK_D = np.array([[0.0, 0.0, 1.0, 0.0]])
PICK_V = np.array([[0.0, 0.0, 0.0, 1.0]])


def feedforward_continuous(p: TableParameters, spec: FeedforwardSpec = FeedforwardSpec()) -> control.StateSpace:
    """The continuous filter floor acceleration [m/s^2] (4) -> feedforward force [N] (4), no delay.

    States per channel: [h1, h2, d, d'] (:func:`floor_integrator`).
    """
    a, b = floor_integrator(spec)
    A = np.kron(np.eye(N_CHANNELS), a)
    cal = np.diag(1.0 / np.asarray(spec.floor_sensor_gains))
    B = np.kron(np.eye(N_CHANNELS), b) @ cal
    Kd, Kdd = cancelling_matrices(p)
    pick_d = np.kron(np.eye(N_CHANNELS), PICK_D)
    pick_v = np.kron(np.eye(N_CHANNELS), PICK_V)
    C = spec.gain * (Kd @ pick_d + Kdd @ pick_v)
    return control.ss(A, B, C, np.zeros((N_CHANNELS, N_CHANNELS)))


def _predicted(sys: control.StateSpace, tau_s: float) -> control.StateSpace:
    """The same filter with its output read ``tau_s`` ahead (input held over the prediction)."""
    A, B, C = np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C)
    n, m = B.shape
    E = linalg.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * tau_s)
    Phi, Gam = E[:n, :n], E[:n, n:]
    return control.ss(A, B, C @ Phi, C @ Gam + np.asarray(sys.D))


def design_feedforward(p: TableParameters, rate_hz: float, spec: FeedforwardSpec = FeedforwardSpec()) -> StepController:
    """The discrete floor feedforward for the loop, as a step object fed with b1..b4 [m/s^2].

    Raises
    ------
    DesignError
        When a corner is not far enough below Nyquist to be discretized.
    """
    nyq = rate_hz / 2
    for key in ("dc_block_hz", "highpass_hz"):
        if getattr(spec, key) >= 0.1 * nyq:
            raise DesignError(f"{getattr(spec, key)} Hz is too close to Nyquist ({nyq} Hz)",
                              f"controllers.feedforward.{key}")
    sys = _predicted(feedforward_continuous(p, spec), spec.delay_samples / rate_hz)
    sysd = control.c2d(sys, 1.0 / rate_hz, method=spec.discretization)
    ff = FloorFeedforward("feedforward", rate_hz, np.asarray(sysd.A), np.asarray(sysd.B), np.asarray(sysd.C),
                          np.asarray(sysd.D))
    # Started from rest on a moving floor, the integrators carry the floor velocity and
    # displacement of the start as an error that the high-passes remove with their slowest
    # time constant: ~5 of them (e^-5 < 1 %) before the output may be applied; the DC blocker's
    # double pole decays as (1 + w1 t) e^(-w1 t), below 1 % after w1 t = 6.64.
    ff.settle_s = max(6.64 / (2 * np.pi * spec.dc_block_hz),
                      5.0 / (spec.highpass_damping * 2 * np.pi * spec.highpass_hz))
    return ff


def random_walk_force_rms(ff: StepController, random_walk_m_per_s2_per_sqrt_s: float,
                          band_hz: tuple[float, float] | None = None) -> np.ndarray:
    """RMS force [N] per actuator that independent bias random walks on the four floor sensors
    cause through the discrete feedforward ``ff`` (module docstring).

    A random walk with rms change sigma sqrt(t) has the one-sided PSD 2 sigma^2 / w^2; the force
    variance is the integral of sum_j |F_ij(e^(jwT))|^2 2 sigma^2 / w^2 over ``band_hz``
    (default 1e-5 Hz to Nyquist; F has a zero of order >= 2 at DC, so the integral converges).
    """
    rate = ff.rate_hz
    lo, hi = band_hz if band_hz is not None else (1e-5, rate / 2)
    f = np.logspace(np.log10(lo), np.log10(hi), 4000)
    F = _freq_response(ff.A, ff.B, ff.C, ff.D, np.exp(2j * np.pi * f / rate))
    psd = 2 * random_walk_m_per_s2_per_sqrt_s**2 / (2 * np.pi * f) ** 2
    var = np.trapezoid((np.abs(F) ** 2).sum(axis=2) * psd[:, None], f, axis=0)
    return np.sqrt(var)


class FloorFeedforward(StepController):
    """The discrete floor feedforward: a step object fed with b1..b4 [m/s^2], forces [N] out.

    Attributes
    ----------
    settle_s : float
        How long the filter must run on the floor readings after starting from rest before its
        output is the feedforward force (its start transient has decayed to ~1 %) [s].
    """

    settle_s: float = 0.0

    def same_structure(self, other: object) -> bool:
        """True when ``other``'s state means the same as this one's (same A and B: the floor
        estimate does not depend on the plant, only the output matrices do), so it can be copied."""
        return (isinstance(other, FloorFeedforward) and other.A.shape == self.A.shape
                and bool(np.array_equal(other.A, self.A)) and bool(np.array_equal(other.B, self.B)))


def transmissibility_with_feedforward(p: TableParameters, rate_hz: float, fb: StepController | None,
                                      ff: StepController | None, freqs_hz: np.ndarray,
                                      plant: DiscretePlant | None = None) -> np.ndarray:
    """Heave transmissibility z_c / d of the sampled loop with feedback ``fb`` and feedforward ``ff``.

    The loop of :func:`avis.controllers.sampled.analyze_loop` (point samples, one sample of
    computation delay, zero-order hold) with the equal floor motion d = e^(j w t) also read by
    the floor sensors, b = -w^2 d: the forces v = K(z) y + F(z) b act one sample later, so

        (I - P_w z^-1 K) y = G_yd + P_w z^-1 F b,   z_c = G_zd + G_zu H_0 z^-1 (K y + F b).
    """
    f = np.asarray(freqs_hz, dtype=float)
    T = 1.0 / rate_hz
    plant = plant or discrete_plant(p, rate_hz)
    w = 2 * np.pi * f
    zf = np.exp(1j * w * T)
    ones = np.ones(N_CHANNELS)
    G_yd = base_response(p, f, "actuator_accel") @ ones
    G_zd = transmissibility(p, f)
    G_zu = force_response(p, f, "generalized_disp")[:, 0, :]
    Pw = _freq_response(plant.Ad, plant.Bd, plant.C, plant.D, zf)
    zero = np.zeros((len(f), N_CHANNELS, N_CHANNELS), complex)
    K = zero if fb is None else _freq_response(fb.A, fb.B, fb.C, fb.D, zf)
    F = zero if ff is None else _freq_response(ff.A, ff.B, ff.C, ff.D, zf)
    Kd, Fb = K / zf[:, None, None], (F @ ones) * (-(w**2))[:, None] / zf[:, None]
    rhs = G_yd + (Pw @ Fb[:, :, None])[:, :, 0]
    y = np.linalg.solve(np.eye(N_CHANNELS) - Pw @ Kd, rhs[:, :, None])[:, :, 0]
    v = (Kd @ y[:, :, None])[:, :, 0] + Fb
    H0 = (1 - np.exp(-1j * w * T)) / (1j * w * T)
    return G_zd + np.einsum("fi,fi->f", G_zu, v) * H0
