"""Model-based floor feedforward: the force that cancels what the floor motion pushes into the plate.

The floor moves the plate only through the mounts: in M q'' + D q' + K q = Fu u + Fd d + Fdd d'
(seed eq. 20) the floor displacement d and velocity d' under the springs enter as the spring
and damper forces Fd d + Fdd d' (eqs. 25-26). Actuator forces

    u_ff = -Fu^+ (Fd d + Fdd d')                          (Fu^+ the pseudo-inverse of eq. 24)

cancel that generalized force exactly (Fu has full row rank), so with u = u_fb + u_ff the
floor has no path left to the plate and the feedback sees nothing to correct.

The floor sensors read acceleration b = d''. The displacement and velocity come from a double
integration made causal and drift-free by high-passes far below the band: per channel

    d = H(s) b / s^2,   H(s) = s / (s + w1) * s^2 / (s^2 + 2 zeta wc s + wc^2)

(a first-order DC blocker, so a sensor offset gives no force, and a second-order high-pass, so
the integrated displacement stays bounded). Below the corners the feedforward fades out; at
f >> fc its relative error is about (w1 + 2 zeta wc) / w.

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

from avis.plant import TableParameters, base_response, force_response, transmissibility
from avis.plant.geometry import N_CHANNELS
from avis.plant.model import build_matrices

from avis.controllers.sampled import DiscretePlant, _freq_response, discrete_plant
from avis.controllers.spec import DesignError
from avis.controllers.step import StepController


@dataclass(frozen=True)
class FeedforwardSpec:
    """How the floor feedforward is built.

    Attributes
    ----------
    dc_block_hz : float
        Corner of the first-order DC blocker on each floor reading [Hz] (sensor offset).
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

    dc_block_hz: float = 0.05
    highpass_hz: float = 0.05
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
    raw = dict(cfg.section("controllers").get("feedforward") or {})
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


def feedforward_continuous(p: TableParameters, spec: FeedforwardSpec = FeedforwardSpec()) -> control.StateSpace:
    """The continuous filter floor acceleration [m/s^2] (4) -> feedforward force [N] (4), no delay.

    States per channel: [h, d, d'] with h the DC blocker's state (b_hp = b - w1 h, h' = b - w1 h
    ... written as h' = -w1 h + b) and d'' = b_hp - 2 zeta wc d' - wc^2 d.
    """
    w1 = 2 * np.pi * spec.dc_block_hz
    wc = 2 * np.pi * spec.highpass_hz
    z = spec.highpass_damping
    a = np.array([[-w1, 0.0, 0.0], [0.0, 0.0, 1.0], [-w1, -wc**2, -2 * z * wc]])
    b = np.array([[1.0], [0.0], [1.0]])
    A = np.kron(np.eye(N_CHANNELS), a)
    cal = np.diag(1.0 / np.asarray(spec.floor_sensor_gains))
    B = np.kron(np.eye(N_CHANNELS), b) @ cal
    Kd, Kdd = cancelling_matrices(p)
    pick_d = np.kron(np.eye(N_CHANNELS), np.array([[0.0, 1.0, 0.0]]))
    pick_v = np.kron(np.eye(N_CHANNELS), np.array([[0.0, 0.0, 1.0]]))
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
    # time constant: ~5 of them (1 %) before the output may be applied.
    slowest = min(2 * np.pi * spec.dc_block_hz, spec.highpass_damping * 2 * np.pi * spec.highpass_hz)
    ff.settle_s = 5.0 / slowest
    return ff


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
