"""The control loop's status, as the socket's ``status`` request and the live view read it."""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

from avis import kernels
from avis.drivers.base import DriverState, LinkFault

from avis.runtime.bundle import ACTIVE_MODES, FEEDFORWARD_MODES

if TYPE_CHECKING:
    from avis.runtime.loop import ControlLoop


def _payload_summary(loop: "ControlLoop") -> dict:
    """The bundle's summary, without the +ff modes when the driver has no floor sensors."""
    out = loop.bundle.summary()
    if not loop.driver.has_base_sensors:
        out["modes"] = [m for m in out["modes"] if m not in FEEDFORWARD_MODES]
    return out


def _timing(loop: "ControlLoop") -> dict:
    t = loop.stats.summary()
    spun = getattr(loop.clock, "spun_s", None)
    if spun is not None and loop.stats.elapsed_s > 0:
        # Measured share of the time the loop thread is runnable (ticks + spinning): under
        # SCHED_FIFO it must stay below the kernel's RT budget or the thread is throttled.
        busy = (loop.stats.busy_s + spun) / loop.stats.elapsed_s
        t["busy_fraction"] = busy
        frac = (loop.realtime or {}).get("rt_fraction")
        t["rt_throttling_risk"] = bool(frac is not None and busy > 0.9 * frac)
    return t


def driver_status(driver: Any) -> dict:
    """The driver's name and state, true to its link.

    Parameters
    ----------
    driver : Driver
        The loop's driver; a link driver (CAN, serial) also reports its link.

    Returns
    -------
    dict
        ``name``, ``state`` (the lifecycle's, but ``link_down`` while an active link driver has
        no link or its last read timed out or saw bus errors: "active" there was untrue), and
        ``link`` for a link driver (``up``, ``last_faults``, counters).
    """
    out: dict[str, Any] = {"name": driver.name, "state": driver.state.value}
    link_status = getattr(driver, "link_status", None)
    if callable(link_status):
        link = link_status()
        faults = getattr(driver, "last_faults", LinkFault.NONE)
        down = not link.get("up", True) or bool(faults & (LinkFault.TIMEOUT | LinkFault.BUS_ERROR))
        out["link"] = link
        if driver.state is DriverState.ACTIVE and down:
            out["state"] = "link_down"
    return out


def loop_status(loop: "ControlLoop") -> dict:
    """The status of ``loop``: tick, mode, payload, fault, forces, limits, supervisor, timing, ...

    Parameters
    ----------
    loop : ControlLoop

    Returns
    -------
    dict
        JSON-able (the socket's ``status`` reply).
    """
    fault = loop.supervisor.fault
    lim = loop.limiter
    return {
        "tick": loop.tick,
        "slot": loop.slot,
        "loop_time_s": loop.tick * loop.period_s,
        "running": loop.running,
        "stopping": loop.stopping,
        "mode": loop.mode,
        "payload": _payload_summary(loop),
        "fault": None if fault is None else fault.to_dict(),
        "last_ramp": loop.last_ramp,
        "forces_N": lim.out.tolist(),
        "limits": {"force_limit_N": lim.force_limit_N, "slew_step_N": lim.max_step_N,
                   "saturated_ticks": lim.saturated_ticks, "slewed_ticks": lim.slewed_ticks},
        "supervisor": loop.supervisor.status(),
        "timing": _timing(loop),
        "rate_hz": loop.settings.rate_hz,
        "realtime": loop.realtime,
        "excitation": None if loop.excitation is None else loop.excitation.spec.to_dict(),
        "recording": None if loop.recorder is None else loop.recorder.status(),
        "events": list(loop.events)[-10:],
        "driver": driver_status(loop.driver),
        "modes": list(ACTIVE_MODES),
        "feedforward": loop.floor.status(loop.supervisor.floor_failed, loop.tick, loop.period_s),
        "kernels": kernels.describe(),
    }
