"""Timing statistics of the loop: lateness (jitter), measured period, execution time, overruns.

The loop stores three floats per tick into preallocated ring arrays (no allocation); the
percentiles are computed only when someone asks (status requests, off the loop thread).
"""
from __future__ import annotations

import numpy as np


class LoopStats:
    """Ring of the last ``window`` ticks' timing plus all-time counters.

    Parameters
    ----------
    window : int
        Ticks kept for the percentiles.
    period_s : float
        Nominal period [s].
    """

    def __init__(self, window: int, period_s: float) -> None:
        self.window = int(window)
        self.period_s = float(period_s)
        self._late = np.zeros(self.window)
        self._period = np.zeros(self.window)
        self._exec = np.zeros(self.window)
        self.reset()

    def reset(self) -> None:
        self._i = 0
        self.n = 0
        self.overruns = 0
        self.skipped_slots = 0
        self.max_lateness_s = 0.0
        self.max_exec_s = 0.0
        self.busy_s = 0.0  # execution time summed (duty cycle)
        self.elapsed_s = 0.0

    def record(self, lateness_s: float, period_s: float, exec_s: float) -> None:
        """One tick: how late it woke [s], time since the previous tick's wake-up [s], how long it ran [s]."""
        i = self._i
        self._late[i] = lateness_s
        self._period[i] = period_s
        self._exec[i] = exec_s
        self._i = i + 1 if i + 1 < self.window else 0
        self.n += 1
        if lateness_s > self.max_lateness_s:
            self.max_lateness_s = lateness_s
        if exec_s > self.max_exec_s:
            self.max_exec_s = exec_s
        self.busy_s += exec_s
        self.elapsed_s += period_s

    def overrun(self, slots_skipped: int) -> None:
        """A tick ended after the next deadline; ``slots_skipped`` deadlines were dropped."""
        self.overruns += 1
        self.skipped_slots += slots_skipped

    #: Keys computed over the window; ``None`` until the loop has ticked, so that the status
    #: a client reads always has the same keys (a status taken before the first tick is valid).
    WINDOW_KEYS = ("lateness_p50_us", "lateness_p99_us", "lateness_window_max_us", "exec_p50_us", "exec_p99_us",
                   "period_mean_us", "period_std_us")

    def summary(self) -> dict:
        """Percentiles in microseconds over the window, counters over the whole run.

        Returns
        -------
        dict
            Always the same keys; the window statistics (:attr:`WINDOW_KEYS`) are ``None`` while
            no tick has been recorded.
        """
        n = min(self.n, self.window)
        out: dict = {"ticks": self.n, "window": n, "overruns": self.overruns, "skipped_slots": self.skipped_slots,
                     "max_lateness_us": self.max_lateness_s * 1e6, "max_exec_us": self.max_exec_s * 1e6,
                     "duty_cycle": self.busy_s / self.elapsed_s if self.elapsed_s > 0 else None}
        out.update(dict.fromkeys(self.WINDOW_KEYS))
        if n == 0:
            return out
        late = self._late[:n].copy() * 1e6
        ex = self._exec[:n].copy() * 1e6
        per = self._period[:n].copy() * 1e6
        p50, p99 = np.percentile(late, [50, 99])
        e50, e99 = np.percentile(ex, [50, 99])
        out.update(zip(self.WINDOW_KEYS, map(float, (p50, p99, late.max(), e50, e99, per.mean(), per.std()))))
        return out


class TimingWatchdog:
    """Latches a ``timing`` fault when the loop loses too many of its slots.

    A loop that skips most of its slots does not sample the table it controls: the controller
    was designed for one sample per period (ZOH + one sample of delay), so at a lost fraction
    of ``timing_fault_fraction`` of the slots within ``timing_window_s`` the supervisor stops
    it. Only skipped slots are counted (every overrun skips at least one), over consecutive
    windows of slots; the loop calls :meth:`lost` only when it overran while commanding forces
    (a controller or an excitation), so a loop on time costs nothing.

    Parameters
    ----------
    settings : SupervisorSettings
        ``timing_window_s`` and ``timing_fault_fraction``.
    period_s : float
    """

    def __init__(self, settings: "object", period_s: float) -> None:
        self.window_slots = max(1, int(round(getattr(settings, "timing_window_s") / period_s)))
        self.fraction = float(getattr(settings, "timing_fault_fraction"))
        self.period_s = float(period_s)
        self._start_slot = 0
        self._skipped = 0
        self._overruns = 0

    def lost(self, skipped: int, slot: int, tick: int) -> str | None:
        """An overrun skipped ``skipped`` slots; the loop is now at ``slot``. Returns the
        fault message when the window's lost fraction exceeds the limit, else None."""
        if slot - self._start_slot > self.window_slots:  # a new window
            self._start_slot, self._skipped, self._overruns = slot - skipped - 1, 0, 0
        self._skipped += skipped
        self._overruns += 1
        span = max(slot - self._start_slot, 1)
        if span >= self.window_slots // 4 and self._skipped > self.fraction * self.window_slots:
            return (f"{self._skipped} of {span} slots skipped ({self._skipped / span:.0%}) and {self._overruns} "
                    f"overruns in {span * self.period_s:.2f} s (limit {self.fraction:.0%} of "
                    f"{self.window_slots * self.period_s:g} s): the loop does not sample the table at its rate")
        return None
