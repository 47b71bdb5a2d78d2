"""Real-time scheduling, memory locking and CPU affinity for the loop thread, when permitted.

Each measure is tried, and what happened is reported (status ``realtime`` block), never
assumed: an unprivileged process gets EPERM for SCHED_FIFO and ENOMEM/EPERM for mlockall,
and says so instead of failing.

Why not trust SCHED_FIFO blindly: the kernel's real-time throttling gives all SCHED_FIFO
threads together only ``sched_rt_runtime_us`` of every ``sched_rt_period_us`` (default 950 ms
of 1 s); a loop that spins through its whole period would be stopped for the remaining 50 ms
every second, far worse than normal scheduling. The loop therefore sleeps most of each period
(see avis.runtime.clock.WallClock) and the report includes the budget and the spin fraction so
a person can see the margin.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import resource
import sys
from pathlib import Path

from avis.runtime.settings import RuntimeSettings

_MCL_CURRENT, _MCL_FUTURE = 1, 2
_MIN_MEMLOCK_BYTES = 1 << 30
GIL_SWITCH_INTERVAL_S = 1e-4


class _Skip(Exception):
    pass


def _read_int(path: str) -> int | None:
    try:
        return int(Path(path).read_text().strip())
    except (OSError, ValueError):
        return None


def rt_budget() -> dict:
    """The kernel's real-time throttling budget (None where unreadable)."""
    runtime_us = _read_int("/proc/sys/kernel/sched_rt_runtime_us")
    period_us = _read_int("/proc/sys/kernel/sched_rt_period_us")
    frac = runtime_us / period_us if runtime_us is not None and period_us and runtime_us >= 0 else None
    return {"sched_rt_runtime_us": runtime_us, "sched_rt_period_us": period_us, "rt_fraction": frac}


def apply_realtime(settings: RuntimeSettings) -> dict:
    """Apply what ``settings`` asks for to the *calling* thread (call it from the loop thread).

    Returns
    -------
    dict
        ``scheduler`` ("SCHED_FIFO prio N" or "SCHED_OTHER"), ``scheduler_error``, ``mlock``
        (bool), ``mlock_error``, ``cpu`` (pinned CPU or None), ``affinity_error``, the RT budget and
        ``spin_fraction`` (spin_s / period, the part of each period the loop busy-waits).
    """
    report: dict = {"scheduler": "SCHED_OTHER", "scheduler_error": None, "mlock": False, "mlock_error": None,
                    "cpu": None, "affinity_error": None}
    if settings.realtime:
        try:
            # pid 0 is the calling thread on Linux, so only the loop thread becomes real-time.
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.rt_priority))
            report["scheduler"] = f"SCHED_FIFO prio {settings.rt_priority}"
        except (OSError, AttributeError) as exc:
            report["scheduler_error"] = f"not permitted: {getattr(exc, 'strerror', None) or exc}"
    else:
        report["scheduler_error"] = "not requested (runtime.realtime: false)"
    if settings.lock_memory:
        soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
        libc_name = ctypes.util.find_library("c")
        limit = "unlimited" if soft == resource.RLIM_INFINITY else f"{soft // 1024} KiB"
        if soft != resource.RLIM_INFINITY and soft < _MIN_MEMLOCK_BYTES:
            # MCL_FUTURE under a small limit would make later allocations fail: do not try.
            report["mlock_error"] = f"RLIMIT_MEMLOCK is only {limit} (set LimitMEMLOCK=infinity)"
            libc_name = None
        try:
            if libc_name is None:
                raise _Skip

            libc = ctypes.CDLL(libc_name, use_errno=True)
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
                report["mlock"] = True
            else:
                err = ctypes.get_errno()
                report["mlock_error"] = f"{os.strerror(err)} (RLIMIT_MEMLOCK {limit})"
        except _Skip:
            pass
        except (OSError, AttributeError) as exc:
            report["mlock_error"] = str(exc)
    else:
        report["mlock_error"] = "not requested (runtime.lock_memory: false)"
    if settings.cpu is not None:
        try:
            os.sched_setaffinity(0, {settings.cpu})
            report["cpu"] = settings.cpu
        except (OSError, ValueError) as exc:
            report["affinity_error"] = f"cannot pin to CPU {settings.cpu}: {getattr(exc, 'strerror', None) or exc}"
    # Other Python threads (recorder, socket) hold the GIL for up to the switch interval
    # (default 5 ms) before the loop thread gets it back: ten periods. Shorten it.
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    report["gil_switch_interval_s"] = sys.getswitchinterval()
    report.update(rt_budget())
    report["spin_fraction"] = min(1.0, settings.spin_s * settings.rate_hz)
    return report
