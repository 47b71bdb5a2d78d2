"""Force limits of the hot path: saturation, slew rate, and the ramp to zero after a fault.

Everything works in place on preallocated arrays (no allocation per tick). The applied force
is fed back to the controller (``ctrl.applied``) so its integrators do not wind up while the
limiter holds the command back.
"""
from __future__ import annotations

import math

import numpy as np

from avis.plant.geometry import N_CHANNELS

from avis import kernels

from avis.runtime.settings import LimitSettings

_max = np.maximum.reduce  # direct ufunc reductions: ndarray.max() adds a Python wrapper
_min = np.minimum.reduce


class ForceLimiter:
    """Clip each commanded force to +-force_limit_N, then limit its change per tick.

    Parameters
    ----------
    limits : LimitSettings
    period_s : float
        Loop period [s]; the slew limit becomes a largest step of slew_limit_N_per_s * period_s.

    Attributes
    ----------
    out : ndarray, shape (4,)
        The force applied this tick [N] (the object is reused every tick).
    saturated : bool
        The last request asked for more than the force limit on some channel.
    slewed : bool
        The last request was held back by the slew limit on some channel.
    request_peak_N : float
        Largest magnitude of the last request [N] (before limiting), for the supervisor.
    """

    def __init__(self, limits: LimitSettings, period_s: float) -> None:
        self.period_s = float(period_s)
        self.out = np.zeros(N_CHANNELS)
        self._req = np.zeros(N_CHANNELS)
        self._step = np.zeros(N_CHANNELS)
        self._ramp_step = np.zeros(N_CHANNELS)
        self._ramp_left = 0
        self.saturated = False
        self.slewed = False
        self.request_peak_N = 0.0
        self.saturated_ticks = 0  # counters for the status
        self.slewed_ticks = 0
        self._limit = None if kernels.compiled is None else kernels.compiled.limit
        self.set_limits(limits)

    def set_limits(self, limits: LimitSettings) -> None:
        """New limits (a payload swap); takes effect on the next tick."""
        self.limits = limits
        self.force_limit_N = float(limits.force_limit_N)
        self.max_step_N = float(limits.slew_limit_N_per_s) * self.period_s

    def reset(self, force_N: np.ndarray | None = None) -> None:
        """Forget the history: the applied force becomes ``force_N`` (zeros by default)."""
        self.out[:] = 0.0 if force_N is None else force_N
        self._ramp_left = 0
        self.saturated = self.slewed = False

    def apply(self, request_N: np.ndarray) -> np.ndarray:
        """Limit ``request_N`` [N]; returns :attr:`out`, updated in place.

        Finite requests take a plain-float path: two ``tolist`` calls, a few dozen float
        operations and one slice assignment (each numpy call on four values costs ~0.5-1 us
        of overhead, more than all the arithmetic); it gives bit for bit what
        :meth:`_apply_array` gives. Non-finite requests take that array path.

        A request within both limits is applied exactly as asked (not as out + (r - out),
        which differs in the last bit): the controller then sees that nothing was limited
        and skips its anti-windup correction.
        """
        limit = self._limit
        if limit is not None:  # the same arithmetic, compiled (avis.kernels)
            try:
                res = limit(request_N, self.out, self.force_limit_N, self.max_step_N)
            except (TypeError, ValueError):  # not four float64 values
                return self._apply_plain(kernels.as_float4(request_N))
            if res is None:  # NaN or inf somewhere (or a float overflow)
                return self._apply_array(request_N)
            self.request_peak_N, flags = res
            self.saturated = sat = bool(flags & 1)
            self.slewed = slew = bool(flags & 2)
            self.saturated_ticks += sat
            self.slewed_ticks += slew
            return self.out
        return self._apply_plain(request_N)

    def _apply_plain(self, request_N: np.ndarray) -> np.ndarray:
        """:meth:`apply` on plain floats (the reference of the compiled kernel)."""
        r0, r1, r2, r3 = request_N.tolist()
        if not math.isfinite(r0 + r1 + r2 + r3):  # NaN or inf somewhere (or a float overflow)
            return self._apply_array(request_N)
        lim, step, out = self.force_limit_N, self.max_step_N, self.out
        peak = max(max(r0, r1, r2, r3), -min(r0, r1, r2, r3))  # max |r| in two calls, not five
        self.request_peak_N = peak
        if peak > lim:
            self.saturated = True
            self.saturated_ticks += 1
            r0, r1, r2, r3 = (-lim if v < -lim else lim if v > lim else v for v in (r0, r1, r2, r3))
        else:
            self.saturated = False
        o0, o1, o2, o3 = out.tolist()
        d0, d1, d2, d3 = r0 - o0, r1 - o1, r2 - o2, r3 - o3
        if max(d0, d1, d2, d3) > step or min(d0, d1, d2, d3) < -step:
            d0, d1, d2, d3 = (-step if v < -step else step if v > step else v for v in (d0, d1, d2, d3))
            self.slewed = True
            self.slewed_ticks += 1
            out[:] = (o0 + d0, o1 + d1, o2 + d2, o3 + d3)
        else:
            self.slewed = False
            out[:] = (r0, r1, r2, r3)
        return out

    def _apply_array(self, request_N: np.ndarray) -> np.ndarray:
        """:meth:`apply` with ufuncs on arrays; any request, NaN and inf included."""
        lim, step = self.force_limit_N, self.max_step_N
        req, d, out = self._req, self._step, self.out
        np.abs(request_N, out=req)
        self.request_peak_N = peak = float(_max(req))
        self.saturated = peak > lim
        if self.saturated:
            self.saturated_ticks += 1
        if not peak < math.inf:  # NaN or inf: keep the last force, the supervisor trips on it
            self.slewed = False
            return out
        if self.saturated:
            np.minimum(request_N, lim, out=req)
            np.maximum(req, -lim, out=req)
            np.subtract(req, out, out=d)
        else:
            np.subtract(request_N, out, out=d)
        if _max(d) > step or _min(d) < -step:
            np.minimum(d, step, out=d)
            np.maximum(d, -step, out=d)
            self.slewed = True
            self.slewed_ticks += 1
            out += d
        else:
            self.slewed = False
            out[:] = req if self.saturated else request_N
        return out

    # ramp to zero ----------------------------------------------------------------------
    def start_ramp(self, ramp_time_s: float) -> None:
        """Begin a linear ramp of every force from its present value to zero in ``ramp_time_s``.

        Each channel moves by a constant step so that all reach zero together on tick
        ceil(ramp_time_s / period_s); the ramp is never slower than the configured time.
        """
        ticks = max(1, int(math.ceil(ramp_time_s / self.period_s - 1e-9)))
        np.abs(self.out, out=self._ramp_step)
        self._ramp_step /= ticks
        self._ramp_left = ticks

    @property
    def ramping(self) -> bool:
        return self._ramp_left > 0

    def ramp(self) -> np.ndarray:
        """One tick of the ramp; returns :attr:`out` (exact zeros once the ramp is over)."""
        if self._ramp_left <= 1:
            self.out[:] = 0.0
            self._ramp_left = 0
        else:
            np.minimum(self.out, self._ramp_step, out=self._step)
            np.maximum(self._step, -self._ramp_step, out=self._step)
            self.out -= self._step
            self._ramp_left -= 1
        self.saturated = self.slewed = False
        return self.out
