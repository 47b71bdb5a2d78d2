"""The fixed-rate control loop: read -> supervise -> control -> limit -> write -> record.

One thread runs :meth:`ControlLoop.run`; everything else talks to it through :meth:`submit`,
which queues a function the loop executes at the next tick boundary (so a mode change or a
payload swap always happens between two ticks, never inside one) and returns a Future. What
those functions do is in avis.runtime.commands; this module is the tick.

Timing: deadlines are absolute, ``D[k+1] = D[k] + T``. A tick that ends after the next
deadline is an *overrun*: the loop skips every slot that has already passed and waits for the
first future one (it never runs ticks back to back to catch up, which would feed the
controller samples at the wrong spacing) and counts the overrun and the skipped slots. The
recording has one row per executed tick (its ``t`` is tick / rate) plus the driver's frame
sequence number ``seq``: with the simulated plant, which advances one sample per tick, that
time is exact; with hardware, a skipped slot shows as a jump in ``seq``.

Safety: a supervisor fault, a driver error on write, a controller that raises or returns
non-finite forces, and any unexpected exception all end with the forces ramped (or, for an
exception the loop cannot survive, set) to zero and the reason recorded in the status, the
event list and the recording's sidecar notes.
"""
from __future__ import annotations

import math
import queue
import threading
from collections import deque
from concurrent.futures import Future
from typing import Any, Callable

import numpy as np

from avis.plant.geometry import N_CHANNELS

from avis import kernels
from avis.drivers.base import ActuatorCommand, Driver, DriverError, DriverTimeoutError

from avis.runtime.bundle import ACTIVE_MODES, FEEDFORWARD_MODES, ControllerBundle
from avis.runtime.clock import Clock
from avis.runtime.commands import LoopCommands, actuator_points
from avis.runtime.excitation import ExcitationPlayer
from avis.runtime.limits import ForceLimiter
from avis.runtime.realtime import apply_realtime
from avis.runtime.recorder import Recorder
from avis.runtime.settings import RuntimeSettings
from avis.runtime.stats import LoopStats, TimingWatchdog
from avis.runtime.offset import OffsetEstimator
from avis.runtime.supervisor import FRAME_CHANNELS, FRAME_OK, FRAME_STALE, Supervisor


class ControlLoop(LoopCommands):
    """The real-time loop and its state.

    Parameters
    ----------
    driver : Driver
        An *active* driver (the caller owns its lifecycle).
    bundle : ControllerBundle
        The payload to start with (mode passive).
    settings : RuntimeSettings
    clock : Clock
        WallClock in the daemon, SimClock in lockstep tests.
    recorder : Recorder, optional
    apply_rt : bool
        Try real-time scheduling / mlock / affinity in :meth:`run` (the daemon; not lockstep tests).
    """

    def __init__(self, driver: Driver, bundle: ControllerBundle, settings: RuntimeSettings, clock: Clock,
                 recorder: Recorder | None = None, apply_rt: bool = False) -> None:
        if abs(bundle.rate_hz - settings.rate_hz) > 1e-9 * settings.rate_hz:
            raise ValueError(f"controllers designed for {bundle.rate_hz} Hz, loop runs at {settings.rate_hz} Hz")
        self.driver = driver
        self.settings = settings
        self.period_s = settings.period_s
        self.clock = clock
        self.bundle = bundle
        self.limiter = ForceLimiter(bundle.limits, self.period_s)
        self.supervisor = Supervisor(bundle.supervisor, self.period_s, actuator_points(bundle))
        self.stats = LoopStats(settings.jitter_window, self.period_s)
        self.recorder = self._adopt(recorder)
        self.tap: Any = None  # a StreamTap while a live view or metrics process reads the ticks
        self.apply_rt = apply_rt
        self.realtime: dict | None = None
        self.mode = "passive"
        self.ctrl: Any = None
        self.excitation: ExcitationPlayer | None = None
        self.events: deque[dict] = deque(maxlen=64)
        self._event_n = 0
        self.tick = 0
        self.slot = 0
        self.running = False
        self.stopped = threading.Event()
        self.exit_reason: str | None = None
        # The command carries the limiter's own output array: no copy per tick.
        self._cmd = ActuatorCommand(self.limiter.out, 0, True)
        self._zero = np.zeros(N_CHANNELS)
        self._req = np.zeros(N_CHANNELS)
        self._share = np.zeros(N_CHANNELS)  # the controller's part of the applied force (anti-windup)
        self._y = np.zeros(N_CHANNELS)  # sanitised sensor values (controller input, recording)
        self._last_y = np.zeros(N_CHANNELS)
        self.offsets = OffsetEstimator(1.0 / self.period_s)  # the plate sensors' offsets, quiet windows only
        self._queue: queue.SimpleQueue[tuple[Callable[[], Any], Future]] = queue.SimpleQueue()
        self._faulted = False
        self._stopping = False
        self._deadline: float | None = None
        self._t0 = 0.0
        self._last_woke = 0.0
        self._link_dead = False  # the last read found the link down: a ramp does not wait for it
        self._ramp_began: tuple[float, str] | None = None  # (clock time, why) while ramping
        self.last_ramp: dict | None = None
        self._watchdog = TimingWatchdog(bundle.supervisor, self.period_s)
        # Floor feedforward (avis.controllers.feedforward): the filter, its latest output, the
        # share of it applied now (fading between 0 and 1) and the buffers of the sum.
        self.ff: Any = None
        self.fx: Any = None  # the adaptive feedforward while loop_shaping+fxlms runs
        self._uff = np.zeros(N_CHANNELS)
        self._ff_part = np.zeros(N_CHANNELS)
        self._ff_applied = self._ff_part  # the feedforward force added this tick (_uff or _ff_part)
        self._vff = np.zeros(N_CHANNELS)
        self._ff_gain = 0.0
        self._ff_target = 0.0
        self._ff_step = 1.0
        self._ff_ready_tick = 0  # the filter's start transient has decayed from this tick on
        self._adopt_feedforward(bundle)

    # ---------------------------------------------------------------- running
    def run(self, max_ticks: int | None = None) -> None:
        """Run ticks until stopped (or ``max_ticks`` more ticks have run)."""
        if self.apply_rt and self.realtime is None:
            self.realtime = apply_realtime(self.settings)
            self._cap_spin_under_fifo()
        self.running = True
        if self._deadline is None:
            self._t0 = self._deadline = self.clock.now()
            self._last_woke = self._t0 - self.period_s
            self._segment()
        end = None if max_ticks is None else self.tick + max_ticks
        try:
            while self.running and (end is None or self.tick < end):
                self._tick()
        except BaseException as exc:
            self.exit_reason = f"loop crashed: {type(exc).__name__}: {exc}"
            self._safe_zero()
            raise
        finally:
            if not self.running:
                self.stopped.set()

    #: Largest share of each period a SCHED_FIFO loop may busy-wait. The kernel throttles a
    #: real-time thread that uses more than sched_rt_runtime_us / sched_rt_period_us (95 %) of a
    #: second: measured here at 5-10 kHz with a 200 us spin, the loop lost ~50 ms once a second.
    #: Real-time wake-ups are precise to ~10 us, so a shorter spin costs no lateness.
    FIFO_SPIN_FRACTION = 0.4

    def _cap_spin_under_fifo(self) -> None:
        rt = self.realtime or {}
        spin = getattr(self.clock, "spin_s", None)
        if spin is None or not str(rt.get("scheduler", "")).startswith("SCHED_FIFO"):
            return
        cap = self.FIFO_SPIN_FRACTION * self.period_s
        if spin > cap:
            self.clock.spin_s = cap  # type: ignore[attr-defined]
            rt["spin_s"] = cap
            rt["spin_fraction"] = self.FIFO_SPIN_FRACTION
            rt["spin_capped"] = f"spin {spin * 1e6:.0f} us -> {cap * 1e6:.0f} us to stay inside the RT budget"

    def run_for(self, seconds: float) -> None:
        """Run for ``seconds`` of loop time (lockstep tests)."""
        self.run(max_ticks=int(round(seconds * self.settings.rate_hz)))

    def _safe_zero(self) -> None:
        self.running = False
        self.limiter.reset()
        self._cmd.force_N[:] = 0.0
        self._cmd.enable = False
        try:
            self.driver.write(self._cmd)
        except Exception as exc:  # nothing more can be done from here; say it
            self._event("error", f"could not write zero forces: {exc}")

    def _sanitised(self, accel: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``accel`` into ``out`` with NaN and inf as 0 and the ignored channels at 0: what a
        controller may read when a frame is not clean."""
        np.copyto(out, accel)
        np.nan_to_num(out, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
        out[self.supervisor.ignored] = 0.0
        return out

    def _tick(self) -> None:
        clock, sup, lim = self.clock, self.supervisor, self.limiter
        deadline: float = self._deadline  # type: ignore[assignment]  # set by run() before the first tick
        woke = clock.wait_until(deadline)
        if not self._queue.empty():
            self._drain_commands()
        tick = self.tick
        t = tick * self.period_s  # loop time: the one clock of events, faults and recordings
        frame = None
        if self._link_dead and lim.ramping:
            # A link that is down must not hold up a ramp (each read would wait for its
            # reconnect attempt): the ramp is open-loop, the supervisor reads again once the
            # forces are at zero. A link that is up but late (a read timeout) is still read:
            # the boards answer each command with a sample, and unread samples would shift the
            # samples against the ticks; the ramp, defined in seconds, ends on time anyway,
            # within one read timeout.
            status = FRAME_STALE
        else:
            try:
                frame = self.driver.read()
            except DriverError as exc:
                self._link_dead = not isinstance(exc, DriverTimeoutError)
                status = sup.frame_missing(tick, t, f"{type(exc).__name__}: {exc}")
            else:
                self._link_dead = False
                status = sup.check_frame(frame, tick, t)
        if status == FRAME_CHANNELS:
            status = self._lose_channel(tick, t)
        ff = self.ff
        if ff is not None and frame is not None and status != FRAME_STALE:
            base = frame.base_accel_m_per_s2
            if sup.check_floor(base, tick, t):
                self._uff = ff.step(base)
                fx = self.fx
                if fx is not None:
                    # adapts on the plate's latest (clean) readings; not on a bad frame's
                    self._uff = fx.step(base, frame.accel_m_per_s2 if status == FRAME_OK and not sup.any_ignored
                                        else None)
            else:
                self._lose_floor(tick)
        y = self._y
        if frame is not None and status == FRAME_OK and not sup.any_ignored:
            y = frame.accel_m_per_s2
            self._last_y = y
        elif frame is not None and status != FRAME_STALE:
            self._last_y = y = self._sanitised(frame.accel_m_per_s2, y)
        else:
            y = self._last_y
        ex = self.excitation
        # The sensor offset for a controller's start, only from ticks on which nothing but the
        # floor drives the plate (avis.runtime.offset: a mean over motion is not an offset): no
        # controller, no excitation, no feedforward, and no force left on the actuators.
        if self.ctrl is None and ex is None and self._ff_gain == 0.0 and sup.fault is None and not self._stopping \
                and not lim.out.any():
            if frame is not None and status == FRAME_OK and not sup.any_ignored:
                self.offsets.quiet(y, tick)
        else:
            self.offsets.busy()
        e = self._zero if ex is None else ex.next()
        enable = True
        if sup.fault is not None or self._stopping:
            if sup.fault is not None and not self._faulted:
                self._enter_fault()
            e = self._zero
            if lim.ramping:
                out = lim.ramp(clock.now())
                if not lim.ramping:
                    self._ramp_done(tick)
            else:
                out = lim.out
                enable = False
                if self._stopping:
                    self.running = False
        else:
            ctrl = self.ctrl
            if ctrl is None:
                request = e
            elif status == FRAME_STALE:
                request = lim.out  # no new data: hold the last force
                v = self._share
            else:
                try:
                    v = ctrl.step(y)
                except Exception as exc:
                    sup.trip("controller_error", f"{ctrl.__class__.__name__}.step raised {type(exc).__name__}: {exc}",
                             tick, t)
                    v = lim.out
                g = self._ff_gain
                if g != self._ff_target:
                    g = self._fade()
                if g > 0.0:
                    part = self._uff
                    if g != 1.0:
                        part = np.multiply(part, g, out=self._ff_part)
                    self._ff_applied = part
                    np.add(v, part, out=self._vff)
                    v = self._vff
                if ex is None:
                    request = v
                else:
                    np.add(v, e, out=self._req)
                    request = self._req
            out = lim.apply(request)
            if ex is None or ctrl is None:
                ctrl_peak = lim.request_peak_N if ctrl is not None else 0.0
            else:
                ctrl_peak = float(np.abs(v).max())
            sup.check_command(ctrl_peak, lim.saturated, lim.force_limit_N, tick, t)
            share = self._share
            if ex is None:
                share[:] = out
            else:
                np.subtract(out, e, out=share)
            if self._ff_gain > 0.0:
                share -= self._ff_applied  # the feedback's own part (anti-windup)
            if ctrl is not None and sup.fault is None:
                ctrl.applied(share)
        cmd = self._cmd  # cmd.force_N is lim.out
        cmd.seq = tick
        cmd.enable = enable
        try:
            self.driver.write(cmd)
        except DriverError as exc:
            sup.trip("driver_write", f"{type(exc).__name__}: {exc}", tick, t)
        rec, tap = self.recorder, self.tap
        if rec is not None or tap is not None:
            base = None if frame is None else frame.base_accel_m_per_s2
            if base is not None and sup.floor_failed is not None:
                # A failed floor sensor may read NaN, which the recording format has no place
                # for: recorded as 0 (the segment's notes say the floor was lost, and why).
                base = np.nan_to_num(base, nan=0.0, posinf=0.0, neginf=0.0)
            # seq -1: this row has no reading of its own (none came, or a stale one was held).
            fl, seq = 1.0 if self._faulted else 0.0, -1 if frame is None or status == FRAME_STALE else frame.seq
            if rec is not None:
                rec.push(tick, out, y, base, e, fl, seq)
            if tap is not None:  # the live view's ring (runtime/service/web_tap.py)
                tap.push(tick, out, y, base, e, fl, seq)
        if ex is not None and ex.done:
            self.excitation = None
            self._event("excitation", "excitation finished")
            self._segment()
        now = clock.now()
        self.stats.record(woke - deadline, woke - self._last_woke, now - woke)
        self._last_woke = woke
        self.tick = tick + 1
        nxt = deadline + self.period_s
        if now > nxt:
            skipped = int(math.floor((now - nxt) / self.period_s)) + 1
            nxt += skipped * self.period_s
            self.stats.overrun(skipped)
            self.slot += skipped + 1
            # Counted while forces are commanded (a controller or an excitation runs): passive,
            # the loop controls nothing, and a slow start-up (design and writer processes
            # importing numpy beside it) is no fault.
            if self.ctrl is not None or ex is not None:
                lost = self._watchdog.lost(skipped, self.slot, tick)
                if lost is not None and sup.fault is None:
                    sup.trip("timing", lost, tick, t)
        else:
            self.slot += 1
        self._deadline = nxt

    def _payload_summary(self) -> dict:
        """The bundle's summary, without the +ff modes when the driver has no floor sensors."""
        out = self.bundle.summary()
        if not self.driver.has_base_sensors:
            out["modes"] = [m for m in out["modes"] if m not in FEEDFORWARD_MODES]
        return out

    def _fade(self) -> float:
        """One step of the feedforward's share towards its target (linear, feedforward_fade_s);
        a fade-in waits until the filter has settled."""
        g, target = self._ff_gain, self._ff_target
        if target > g and self.tick < self._ff_ready_tick:
            return g
        g = min(target, g + self._ff_step) if target > g else max(target, g - self._ff_step)
        self._ff_gain = g
        return g

    # ---------------------------------------------------------------- status (any thread)
    def _timing(self) -> dict:
        t = self.stats.summary()
        spun = getattr(self.clock, "spun_s", None)
        if spun is not None and self.stats.elapsed_s > 0:
            # Measured share of the time the loop thread is runnable (ticks + spinning): under
            # SCHED_FIFO it must stay below the kernel's RT budget or the thread is throttled.
            busy = (self.stats.busy_s + spun) / self.stats.elapsed_s
            t["busy_fraction"] = busy
            frac = (self.realtime or {}).get("rt_fraction")
            t["rt_throttling_risk"] = bool(frac is not None and busy > 0.9 * frac)
        return t


    def status(self) -> dict:
        fault = self.supervisor.fault
        out = {
            "tick": self.tick,
            "slot": self.slot,
            "loop_time_s": self.tick * self.period_s,
            "running": self.running,
            "stopping": self._stopping,
            "mode": self.mode,
            "payload": self._payload_summary(),
            "fault": None if fault is None else fault.to_dict(),
            "last_ramp": self.last_ramp,
            "forces_N": self.limiter.out.tolist(),
            "limits": {"force_limit_N": self.limiter.force_limit_N, "slew_step_N": self.limiter.max_step_N,
                       "saturated_ticks": self.limiter.saturated_ticks, "slewed_ticks": self.limiter.slewed_ticks},
            "supervisor": self.supervisor.status(),
            "timing": self._timing(),
            "rate_hz": self.settings.rate_hz,
            "realtime": self.realtime,
            "excitation": None if self.excitation is None else self.excitation.spec.to_dict(),
            "recording": None if self.recorder is None else self.recorder.status(),
            "events": list(self.events)[-10:],
            "driver": {"name": self.driver.name, "state": self.driver.state.value},
            "modes": list(ACTIVE_MODES),
            "feedforward": {"running": self.ff is not None, "applied_share": self._ff_gain,
                            "adaptive_weights": None if self.fx is None else self.fx.weights.tolist(),
                            "warming_up_s": max(0.0, (self._ff_ready_tick - self.tick) * self.period_s)
                            if self.ff is not None else None,
                            "floor_failed": self.supervisor.floor_failed},
            "kernels": kernels.describe(),
        }
        return out
