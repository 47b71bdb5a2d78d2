"""The fixed-rate control loop: read -> supervise -> control -> limit -> write -> record.

One thread runs :meth:`ControlLoop.run`; everything else talks to it through :meth:`submit`,
which queues a function the loop executes at the next tick boundary (so a mode change or a
payload swap always happens between two ticks, never inside one) and returns a Future. What
those functions do is in avis.runtime.commands (functions of the loop, which holds all the
state); this module is the loop object and its tick.

The tick runs a chain of stages: the feedback controller (a
:class:`~avis.controllers.step.StepControllerLike` with its activate / step / applied /
deactivate lifecycle, in the slot :attr:`ControlLoop.ctrl`), then the floor feedforward
(:class:`~avis.runtime.feedforward_stage.FloorFeedforward`, with the FxLMS filter as its
adaptation step), then the excitation, the force limiter and the supervisor's command check.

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

from avis.controllers.step import StepControllerLike
from avis.drivers.base import ActuatorCommand, Driver, DriverError, DriverTimeoutError, SensorFrame

from avis.runtime import commands
from avis.runtime.bundle import ControllerBundle
from avis.runtime.clock import Clock
from avis.runtime.commands import actuator_points
from avis.runtime.excitation import ExcitationPlayer, ExcitationSpec
from avis.runtime.feedforward_stage import FloorFeedforward
from avis.runtime.limits import ForceLimiter
from avis.runtime.loop_status import loop_status
from avis.runtime.realtime import apply_realtime
from avis.runtime.recorder import Recorder
from avis.runtime.settings import RuntimeSettings
from avis.runtime.stats import LoopStats, TimingWatchdog
from avis.runtime.offset import OffsetEstimator
from avis.runtime.supervisor import FRAME_CHANNELS, FRAME_OK, FRAME_STALE, Supervisor


class ControlLoop:
    """The real-time loop and all of its state.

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
        self.recorder: Recorder | None = None
        self.tap: Any = None  # a StreamTap while a live view or metrics process reads the ticks
        self.apply_rt = apply_rt
        self.realtime: dict | None = None
        self.mode = "passive"
        self.ctrl: StepControllerLike | None = None  # the feedback stage (None: passive)
        self.floor = FloorFeedforward(self.supervisor.check_floor)  # the floor-feedforward stage
        self.excitation: ExcitationPlayer | None = None
        self.events: deque[dict] = deque(maxlen=64)
        self.event_n = 0
        self.tick = 0
        self.slot = 0
        self.running = False
        self.stopped = threading.Event()
        self.exit_reason: str | None = None
        # The command carries the limiter's own output array: no copy per tick.
        self._cmd = ActuatorCommand(self.limiter.out, 0, True)
        self._zero = np.zeros(N_CHANNELS)
        self._req = np.zeros(N_CHANNELS)
        self.share = np.zeros(N_CHANNELS)  # the controller's part of the applied force (anti-windup)
        self._y = np.zeros(N_CHANNELS)  # sanitised sensor values (controller input, recording)
        self.last_y = np.zeros(N_CHANNELS)
        self.offsets = OffsetEstimator(1.0 / self.period_s)  # the plate sensors' offsets, quiet windows only
        self.queue: queue.SimpleQueue[tuple[Callable[[], Any], Future]] = queue.SimpleQueue()
        self.faulted = False
        self.stopping = False
        self._deadline: float | None = None
        self._t0 = 0.0
        self._last_woke = 0.0
        self.link_dead = False  # the last read found the link down: a ramp does not wait for it
        self.ramp_began: tuple[float, str] | None = None  # (clock time, why) while ramping
        self.last_ramp: dict | None = None
        self.watchdog = TimingWatchdog(bundle.supervisor, self.period_s)
        self.recorder = commands.adopt_recorder(self, recorder)
        commands.adopt_feedforward(self, bundle)

    # ---------------------------------------------------------------- thread-safe requests
    def submit(self, fn: Callable[[], Any]) -> Future:
        """Run ``fn()`` on the loop thread at the next tick boundary; its result or exception
        lands in the returned Future."""
        fut: Future = Future()
        self.queue.put((fn, fut))
        return fut

    def set_mode(self, mode: str) -> Future:
        """Switch to ``mode`` at a tick boundary (bumpless)."""
        return self.submit(lambda: commands.set_mode(self, mode))

    def install(self, bundle: ControllerBundle) -> Future:
        """Swap to a prepared payload at a tick boundary (bumpless)."""
        return self.submit(lambda: commands.install(self, bundle))

    def reset_fault(self) -> Future:
        """Clear a latched fault at a tick boundary."""
        return self.submit(lambda: commands.reset_fault(self))

    def start_excitation(self, spec: ExcitationSpec) -> Future:
        """Play an excitation from the next tick boundary on."""
        player = ExcitationPlayer(spec, self.settings.rate_hz)  # built here, off the loop thread
        return self.submit(lambda: commands.start_excitation(self, player))

    def stop_excitation(self) -> Future:
        """End the excitation at a tick boundary."""
        return self.submit(lambda: commands.stop_excitation(self))

    def attach_recorder(self, recorder: Recorder | None, note: str | None = None) -> Future:
        """Start recording into ``recorder`` (or stop, with None); the Future gives the old one.
        ``note`` goes into the first segment's sidecar notes."""
        return self.submit(lambda: commands.attach_recorder(self, recorder, note))

    def post_event(self, kind: str, message: str) -> Future:
        """Add an event from another thread (it is logged and kept like the loop's own)."""
        return self.submit(lambda: commands.event(self, kind, message))

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ramp the forces to zero, then leave :meth:`run` (callable from any thread or a signal)."""
        self.queue.put((lambda: commands.begin_stop(self, reason), Future()))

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
            commands.segment(self)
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
            commands.event(self, "error", f"could not write zero forces: {exc}")

    def sanitised(self, accel: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``accel`` into ``out`` with NaN and inf as 0 and the ignored channels at 0: what a
        controller may read when a frame is not clean."""
        np.copyto(out, accel)
        np.nan_to_num(out, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
        out[self.supervisor.ignored] = 0.0
        return out

    def _tick(self) -> None:
        """One tick of the chain: wait, read, supervise, feedback + feedforward, limit, write, record."""
        sup, lim, floor = self.supervisor, self.limiter, self.floor
        deadline: float = self._deadline  # type: ignore[assignment]  # set by run() before the first tick
        woke = self.clock.wait_until(deadline)
        if not self.queue.empty():
            commands.drain(self)
        tick = self.tick
        t = tick * self.period_s  # loop time: the one clock of events, faults and recordings
        frame, status = self._read(tick, t)
        fresh = frame is not None and status != FRAME_STALE
        clean = fresh and status == FRAME_OK and not sup.any_ignored
        if fresh and floor.ff is not None and not floor.sense(frame, clean, tick, t):
            commands.lose_floor(self, tick)
        if clean:
            self.last_y = y = frame.accel_m_per_s2  # type: ignore[union-attr]
        elif fresh:
            self.last_y = y = self.sanitised(frame.accel_m_per_s2, self._y)  # type: ignore[union-attr]
        else:
            y = self.last_y
        ex = self.excitation
        # The sensor offset for a controller's start, only from ticks on which nothing but the
        # floor drives the plate (avis.runtime.offset: a mean over motion is not an offset): no
        # controller, no excitation, no feedforward, and no force left on the actuators.
        if self.ctrl is None and ex is None and floor.gain == 0.0 and sup.fault is None and not self.stopping \
                and not lim.out.any():
            if clean:
                self.offsets.quiet(y, tick)
        elif not self.offsets.restarted:
            self.offsets.busy()
        e = self._zero if ex is None else ex.next()
        enable = True
        if sup.fault is not None or self.stopping:
            e = self._zero
            out, enable = self._wind_down(tick)
        else:
            out = self._control(status, y, e, ex, tick, t)
        cmd = self._cmd  # cmd.force_N is lim.out
        cmd.seq = tick
        cmd.enable = enable
        try:
            self.driver.write(cmd)
        except DriverError as exc:
            sup.trip("driver_write", f"{type(exc).__name__}: {exc}", tick, t)
        rec, tap = self.recorder, self.tap
        if rec is not None or tap is not None:
            # seq -1: this row has no reading of its own (none came, or a stale one was held).
            base = None if frame is None else frame.base_accel_m_per_s2
            if base is not None and sup.floor_failed is not None:
                base = self._recordable(base)
            fl, seq = 1.0 if self.faulted else 0.0, -1 if frame is None or status == FRAME_STALE else frame.seq
            if rec is not None:
                rec.push(tick, out, y, base, e, fl, seq)
            if tap is not None:  # the live view's ring (runtime/service/web_tap.py)
                tap.push(tick, out, y, base, e, fl, seq)
        if ex is not None and ex.done:
            commands.excitation_done(self)
        now = self.clock.now()
        self.stats.record(woke - deadline, woke - self._last_woke, now - woke)
        self._last_woke = woke
        self.tick = tick + 1
        nxt = deadline + self.period_s
        if now > nxt:
            nxt = self._overrun(now, nxt, tick, t, ex)
        else:
            self.slot += 1
        self._deadline = nxt

    def _read(self, tick: int, t: float) -> tuple[SensorFrame | None, int]:
        """This tick's frame (None when none came) and the supervisor's verdict on it."""
        sup = self.supervisor
        frame = None
        if self.link_dead and self.limiter.ramping:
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
                self.link_dead = not isinstance(exc, DriverTimeoutError)
                status = sup.frame_missing(tick, t, f"{type(exc).__name__}: {exc}")
            else:
                self.link_dead = False
                status = sup.check_frame(frame, tick, t)
        if status == FRAME_CHANNELS:
            status = commands.lose_channel(self, tick, t)
        return frame, status

    def _wind_down(self, tick: int) -> tuple[np.ndarray, bool]:
        """A fault or a stop: the forces ramp to zero, then the actuators are disabled."""
        lim = self.limiter
        if self.supervisor.fault is not None and not self.faulted:
            commands.enter_fault(self)
        if lim.ramping:
            out = lim.ramp(self.clock.now())
            if not lim.ramping:
                commands.ramp_done(self, tick)
            return out, True
        if self.stopping:
            self.running = False
        return lim.out, False

    def _control(self, status: int, y: np.ndarray, e: np.ndarray, ex: ExcitationPlayer | None, tick: int,
                 t: float) -> np.ndarray:
        """The chain's force: feedback, + feedforward, + excitation, limited; then anti-windup."""
        sup, lim, ctrl, floor = self.supervisor, self.limiter, self.ctrl, self.floor
        if ctrl is None:
            request = e
        elif status == FRAME_STALE:
            request = lim.out  # no new data: hold the last force
            v = self.share
        else:
            try:
                v = ctrl.step(y)
            except Exception as exc:
                sup.trip("controller_error", f"{ctrl.__class__.__name__}.step raised {type(exc).__name__}: {exc}",
                         tick, t)
                v = lim.out
            if floor.gain > 0.0 or floor.target != floor.gain:
                v = floor.add(v, tick)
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
        share = self.share
        if ex is None:
            share[:] = out
        else:
            np.subtract(out, e, out=share)
        if floor.gain > 0.0:
            floor.remove(share)  # the feedback's own part (anti-windup)
        if ctrl is not None and sup.fault is None:
            ctrl.applied(share)
        return out

    @staticmethod
    def _recordable(base: np.ndarray) -> np.ndarray:
        """The floor readings as recorded after a floor failure: a failed floor sensor may read
        NaN, which the recording format has no place for, so 0 for NaN and inf (the segment's
        notes say the floor was lost, and why)."""
        return np.nan_to_num(base, nan=0.0, posinf=0.0, neginf=0.0)

    def _overrun(self, now: float, nxt: float, tick: int, t: float, ex: ExcitationPlayer | None) -> float:
        """The tick ended after the next deadline: skip the slots already passed; the next deadline."""
        skipped = int(math.floor((now - nxt) / self.period_s)) + 1
        nxt += skipped * self.period_s
        self.stats.overrun(skipped)
        self.slot += skipped + 1
        # Counted while forces are commanded (a controller or an excitation runs): passive,
        # the loop controls nothing, and a slow start-up (design and writer processes
        # importing numpy beside it) is no fault.
        if self.ctrl is not None or ex is not None:
            lost = self.watchdog.lost(skipped, self.slot, tick)
            if lost is not None and self.supervisor.fault is None:
                self.supervisor.trip("timing", lost, tick, t)
        return nxt

    def status(self) -> dict:
        """The loop's status (any thread; avis.runtime.loop_status)."""
        return loop_status(self)
