"""The accelerometers' offset, estimated only where it cannot be mistaken for motion.

A controller with a slow offset high-pass and leaky integrator (loop shaping, 0.02 Hz) that is
switched on with a 1-2 cm/s^2 sensor offset sees the offset as a step and turns it into a
skyhook "velocity" of ~0.1 m/s: the 20 N actuators saturate within ~2 s. It must start in the
offset's steady state (:meth:`avis.controllers.step.StepController.initialize`), which needs
the offset. The plate on its springs has no mean acceleration, so the mean of the readings over
a window of T seconds is the offset plus (v(T) - v(0)) / T, the change of the plate's velocity
over the window divided by T. That bound holds only while nothing drives the plate but the
floor:

- the loop is passive and the actuators hold no force (a running controller's own force moves
  the plate and may hold it against a wrongly estimated offset), and
- nothing is injected (no excitation, no commissioning multisine: a multisine with 0.25 Hz lines
  moves the plate at a few mm/s at its lowest lines, which a 1 s mean takes for an offset --
  that is how an earlier running-mean estimate made commissioning saturate after its swap), and
- the ringing of the last injection has died out: ``settle_s`` = 3 s after it, six time constants
  of the passive mount resonance (9.1 Hz, zeta 0.036, tau = 0.48 s on the default payload).

Bound (default payload, floor 0.01 m/s^2 rms over 1-200 Hz): the passive plate's velocity is
2.1e-4 m/s rms (from the transmissibility, integrated over the floor's band), so over
``window_s`` = 10 s the true mean acceleration is ~sqrt(2) * 2.1e-4 / 10 = 3e-5 m/s^2 rms, 170
times below a 5 mm/s^2 offset; the 1e-4 m/s^2 per-sample white noise adds 1e-4 / sqrt(20000) =
7e-7 m/s^2. What the estimate does not remove is the offset's own change since it was taken
(a drift of 1e-4 m/s^2/s: 1e-3 m/s^2 after 10 s); its age is reported with it.

Anything else (a controller, an excitation, the feedforward fading, a fault) restarts the
window and the settling, and the last complete estimate stays frozen: it is never updated from
a window that saw injected force. Ticks without a clean frame (missing, stale, a lost channel)
are skipped, neither counted nor resetting. Windows follow each other without overlap, so a
long passive stretch keeps the estimate at most ``window_s`` old.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avis.plant.geometry import N_CHANNELS


@dataclass(frozen=True)
class OffsetEstimate:
    """A quiet-window estimate of the four plate accelerometers' offsets.

    Attributes
    ----------
    offset_m_per_s2 : ndarray, shape (4,)
        Mean of the readings over the window [m/s^2].
    window_s : float
        Length of the window [s].
    end_tick : int
        Loop tick at which the window ended.
    """

    offset_m_per_s2: np.ndarray
    window_s: float
    end_tick: int

    def age_s(self, tick: int, period_s: float) -> float:
        """Time since the window ended at loop tick ``tick`` [s]."""
        return (tick - self.end_tick) * period_s


#: Default window of the estimate [s] and quiet time before one may start [s] (module docstring).
WINDOW_S = 10.0
SETTLE_S = 3.0


class OffsetEstimator:
    """Mean of the plate readings over quiet windows (module docstring).

    Parameters
    ----------
    rate_hz : float
        Loop rate [Hz].
    window_s : float
        Length of a window [s].
    settle_s : float
        Quiet time after any injection before a window may start [s].
    """

    def __init__(self, rate_hz: float, window_s: float = WINDOW_S, settle_s: float = SETTLE_S) -> None:
        if not (rate_hz > 0 and window_s > 0 and settle_s >= 0):
            raise ValueError(f"need rate_hz > 0, window_s > 0, settle_s >= 0; got {rate_hz}, {window_s}, {settle_s}")
        self.period_s = 1.0 / rate_hz
        self.window_s = float(window_s)
        self._window = max(1, int(round(window_s * rate_hz)))
        self._settle = int(round(settle_s * rate_hz))
        self._hold = self._settle  # at start-up nothing is known about the plate's motion
        self._sum = np.zeros(N_CHANNELS)
        self._n = 0
        self.estimate: OffsetEstimate | None = None
        #: True while the window and the settling stand restarted (a further :meth:`busy` would
        #: change nothing): the loop skips the call on the hot path then.
        self.restarted = True

    def busy(self) -> None:
        """Something drives the plate this tick: restart the window and the settling."""
        self._hold = self._settle
        if self._n:
            self._n = 0
            self._sum[:] = 0.0
        self.restarted = True

    def quiet(self, accel_m_per_s2: np.ndarray, tick: int) -> None:
        """A clean reading of a tick on which nothing drove the plate (hot path)."""
        self.restarted = False
        if self._hold:
            self._hold -= 1
            return
        np.add(self._sum, accel_m_per_s2, out=self._sum)
        self._n += 1
        if self._n == self._window:
            self.estimate = OffsetEstimate(self._sum / self._n, self.window_s, tick)
            self._n = 0
            self._sum[:] = 0.0

    def describe(self, tick: int) -> str:
        """What a controller started at ``tick`` takes for the offset, in words (segment notes)."""
        est = self.estimate
        if est is None:
            return ("no quiet offset estimate (needs the loop passive with nothing injected for "
                    f"{self._settle * self.period_s + self.window_s:g} s): controller started without one")
        vals = ", ".join(f"{v:.2e}" for v in est.offset_m_per_s2)
        return (f"controller started in the steady state of the sensor offsets [{vals}] m/s^2 "
                f"({est.window_s:g} s quiet passive mean, {est.age_s(tick, self.period_s):.1f} s old)")
