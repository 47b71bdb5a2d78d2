"""Clocks for the control loop: the wall clock of the daemon and the simulated lockstep clock.

The loop never calls ``time`` itself; it asks an injected :class:`Clock` for the time and to
wait until an absolute deadline. That is what lets the hardware-in-the-loop tests run the real
loop code in simulated time, deterministically and faster than real time.
"""
from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """What the loop needs from a clock. Times are seconds on one monotonic time base."""

    def now(self) -> float:
        """The current time [s]."""

    def wait_until(self, deadline_s: float) -> float:
        """Block until ``deadline_s`` (or return at once if it has passed); returns :meth:`now`."""


class WallClock:
    """Monotonic wall clock: sleep until shortly before the deadline, then spin.

    ``time.sleep`` wakes late by the kernel's timer slack plus scheduling latency (typically
    50-150 us on a loaded Linux box), far too coarse for a 500 us period; spinning the whole
    period instead would burn a core and, under SCHED_FIFO, run into the kernel's real-time
    budget (``sched_rt_runtime_us``), which throttles a spinning thread for tens of ms each
    second. So the loop sleeps all but ``spin_s`` and spins only that last bit.

    Parameters
    ----------
    spin_s : float
        How long before the deadline to stop sleeping and start spinning [s].
    """

    def __init__(self, spin_s: float = 2e-4) -> None:
        if not spin_s >= 0:
            raise ValueError(f"spin_s must be >= 0, got {spin_s}")
        self.spin_s = float(spin_s)
        self.spun_s = 0.0  # total time spent busy-waiting [s] (the loop's RT-budget use)
        self._now = time.perf_counter

    def now(self) -> float:
        return self._now()

    def wait_until(self, deadline_s: float) -> float:
        now = self._now()
        remaining = deadline_s - now - self.spin_s
        if remaining > 0:
            time.sleep(remaining)
        now = start = self._now()
        while now < deadline_s:
            now = self._now()
        self.spun_s += now - start
        return now


class SimClock:
    """Simulated time for lockstep runs: waiting jumps to the deadline, nothing ever sleeps.

    Tests can make a tick "take" simulated time with :meth:`advance`, to exercise the overrun
    policy deterministically.

    Parameters
    ----------
    start_s : float
        Initial time [s].
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = float(start_s)

    def now(self) -> float:
        return self._t

    def wait_until(self, deadline_s: float) -> float:
        if deadline_s > self._t:
            self._t = deadline_s
        return self._t

    def advance(self, dt_s: float) -> None:
        """Let ``dt_s`` of simulated time pass (e.g. a tick that is slow on purpose)."""
        if dt_s < 0:
            raise ValueError("time does not run backwards")
        self._t += dt_s
