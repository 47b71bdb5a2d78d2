"""What the control loop does between two ticks: the requests of other threads (mode, payload
swap, fault reset, excitation, recording, stop) and the loop's own transitions (fault, lost
sensor), each run on the loop thread at a tick boundary.

:class:`LoopCommands` is the part of :class:`~avis.runtime.loop.ControlLoop` that changes what
the loop runs; the tick itself (the hot path) is in avis.runtime.loop. Other threads call the
public methods, which only queue a function and return a Future: nothing here runs inside a
tick, so a mode change or a payload swap always happens between two ticks.
"""
from __future__ import annotations

import dataclasses
import queue
from collections import deque
from concurrent.futures import Future
from typing import Any, Callable

import numpy as np

from avis.config.schema_runtime import MAX_RAMP_TIME_S
from avis.errors import AvisError
from avis.jsonable import to_jsonable
from avis.plant import actuator_points_m
from avis.plant.geometry import N_CHANNELS

from avis.runtime.bundle import ALL_MODES, FEEDFORWARD_MODES, MODES, ControllerBundle
from avis.runtime.clock import Clock, SimClock
from avis.runtime.excitation import ExcitationPlayer, ExcitationSpec
from avis.runtime.recorder import Recorder
from avis.runtime.stats import TimingWatchdog
from avis.runtime.limits import ForceLimiter
from avis.runtime.offset import OffsetEstimator
from avis.runtime.settings import RuntimeSettings
from avis.runtime.supervisor import FRAME_OK, Supervisor
from avis.drivers.base import Driver


class CommandRejected(AvisError):
    """A request the loop cannot carry out in its present state; the message says why."""


def actuator_points(bundle: ControllerBundle) -> np.ndarray:
    g = bundle.cfg.section("geometry")
    return actuator_points_m(g["L1_m"], g["L2_m"], g["a_m"])


class LoopCommands:
    """Requests and transitions of :class:`~avis.runtime.loop.ControlLoop` (a mixin: it works on
    the loop's own state, which ControlLoop.__init__ sets up)."""

    # The loop's state this mixin works on, set up by ControlLoop.__init__ (declared here so
    # the type checker sees one definition of each).
    _queue: "queue.SimpleQueue[tuple[Callable[[], Any], Future]]"
    driver: Driver
    settings: RuntimeSettings
    period_s: float
    clock: Clock
    bundle: ControllerBundle
    limiter: ForceLimiter
    supervisor: Supervisor
    recorder: Recorder | None
    excitation: ExcitationPlayer | None
    events: deque[dict]
    exit_reason: str | None
    mode: str
    tick: int
    last_ramp: dict | None
    _event_n: int
    _share: np.ndarray
    _last_y: np.ndarray
    _faulted: bool
    _stopping: bool
    _ramp_began: tuple[float, str] | None
    _sanitised: Callable[[np.ndarray, np.ndarray], np.ndarray]
    offsets: OffsetEstimator
    ctrl: Any
    ff: Any
    _ff_gain: float
    _ff_target: float
    _ff_step: float
    _ff_ready_tick: int
    fx: Any

    # ---------------------------------------------------------------- thread-safe requests
    def submit(self, fn: Callable[[], Any]) -> Future:
        """Run ``fn()`` on the loop thread at the next tick boundary; its result or exception
        lands in the returned Future."""
        fut: Future = Future()
        self._queue.put((fn, fut))
        return fut

    def set_mode(self, mode: str) -> Future:
        return self.submit(lambda: self._set_mode(mode))

    def install(self, bundle: ControllerBundle) -> Future:
        """Swap to a prepared payload at a tick boundary (bumpless)."""
        return self.submit(lambda: self._install(bundle))

    def reset_fault(self) -> Future:
        return self.submit(self._reset_fault)

    def start_excitation(self, spec: ExcitationSpec) -> Future:
        player = ExcitationPlayer(spec, self.settings.rate_hz)  # built here, off the loop thread
        return self.submit(lambda: self._start_excitation(player))

    def stop_excitation(self) -> Future:
        return self.submit(self._stop_excitation)

    def attach_recorder(self, recorder: Recorder | None, note: str | None = None) -> Future:
        """Start recording into ``recorder`` (or stop, with None); the Future gives the old one.
        ``note`` goes into the first segment's sidecar notes."""
        return self.submit(lambda: self._attach_recorder(recorder, note))

    def post_event(self, kind: str, message: str) -> Future:
        """Add an event from another thread (it is logged and kept like the loop's own)."""
        return self.submit(lambda: self._event(kind, message))

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ramp the forces to zero, then leave :meth:`run` (callable from any thread or a signal)."""
        self._queue.put((lambda: self._begin_stop(reason), Future()))

    # ---------------------------------------------------------------- loop-thread handlers
    def _drain_commands(self) -> None:
        while True:
            try:
                fn, fut = self._queue.get_nowait()
            except queue.Empty:
                return
            try:
                result = fn()
            except Exception as exc:
                fut.set_exception(exc)
            else:
                fut.set_result(result)

    def _event(self, kind: str, message: str) -> None:
        self._event_n += 1
        self.events.append({"n": self._event_n, "tick": self.tick, "t_s": self.tick * self.period_s, "kind": kind,
                            "message": message})

    def _meta(self, note: str | None = None) -> dict:
        closed = self.ctrl is not None
        ex = self.excitation
        excitation: list[str] = []
        if ex is not None:
            excitation = ex.columns if closed else [f"u{c}" for c in ex.spec.channels]
        notes = [f"avis runtime, driver {self.driver.name}"]
        if ex is not None:
            notes.append(f"excitation {ex.spec.kind} {ex.spec.level_N:g} N on {ex.columns}")
        if self.supervisor.any_ignored:
            notes.append("sensors ignored: " + ", ".join(str(i + 1) for i in np.flatnonzero(self.supervisor.ignored)))
        if self.supervisor.fault is not None:
            f = self.supervisor.fault
            notes.append(f"fault {f.code}: {f.message}")
        if note:
            notes.append(note)
        # The plan says what was injected (identify picks its estimator from it) and the payload's
        # parameters travel with the data, so a recording identifies without the file it came from.
        return {"mode": "closed_loop" if closed else "open_loop", "controller": self.mode if closed else None,
                "excitation": excitation, "payload": self.bundle.name, "notes": "; ".join(notes),
                "runtime_mode": self.mode, "config": self.bundle.cfg.path,
                "excitation_plan": None if ex is None else ex.plan(),
                "payload_parameters": to_jsonable(dataclasses.asdict(self.bundle.cfg.table))}

    def _segment(self, note: str | None = None) -> None:
        # Every deliberate change (mode, payload, excitation, fault, reset) passes here.
        self.supervisor.hold_off()
        if self.recorder is not None:
            self.recorder.new_segment(self._meta(note))

    def _pick(self, bundle: ControllerBundle, mode: str) -> Any:
        if mode == "passive":
            return None
        if mode in FEEDFORWARD_MODES:
            fb, kind = FEEDFORWARD_MODES[mode]
            if mode in bundle.errors:
                raise CommandRejected(f"mode {mode} is not available for payload {bundle.name}: {bundle.errors[mode]}")
            if not self.driver.has_base_sensors:
                raise CommandRejected(f"mode {mode} needs floor sensors; driver {self.driver.name} has none")
            if self.supervisor.floor_failed is not None:
                raise CommandRejected(f"mode {mode}: floor sensors not usable ({self.supervisor.floor_failed}); "
                                      "send fault-reset once they are repaired")
            if kind not in bundle.feedforward:
                raise CommandRejected(f"mode {mode} is not available for payload {bundle.name}: no {kind} feedforward")
            if kind == "fxlms" and self._ff_gain > 0.0 and bundle.feedforward.get("fxlms") is not self.fx:
                # It learns from zero: taking over from the model feedforward's force would step it.
                raise CommandRejected(f"mode {mode} starts its feedforward from zero: switch to {fb} first and wait "
                                      f"{self.supervisor.settings.feedforward_fade_s:g} s for the model "
                                      "feedforward to fade out")
            mode = fb
        lost = np.flatnonzero(self.supervisor.ignored)
        if lost.size:
            ctrl = bundle.fallbacks.get((mode, int(lost[0]) + 1))
            if ctrl is None:
                raise CommandRejected(f"mode {mode} has no design without sensor {int(lost[0]) + 1}")
            return ctrl
        if mode not in bundle.controllers:
            raise CommandRejected(f"mode {mode} is not available for payload {bundle.name}: "
                                  f"{bundle.errors.get(mode, 'no such design')}")
        return bundle.controllers[mode]

    def _switch(self, mode: str, ctrl: Any) -> None:
        # The feedforward filter runs on every tick (its state tracks the floor whatever the
        # mode); the mode only decides whether its force is applied. Its share fades in or out
        # over feedforward_fade_s so neither entering nor leaving a +ff mode steps the force.
        self._ff_target = 1.0 if mode in FEEDFORWARD_MODES else 0.0
        fx = self.bundle.feedforward.get("fxlms") if mode in FEEDFORWARD_MODES and \
            FEEDFORWARD_MODES[mode][1] == "fxlms" else None
        if fx is not None and fx is not self.fx:
            # The adaptive filter starts from the running model filter's floor estimate (so it
            # needs no settling of its own) and from zero weights: it learns them here.
            fx.reset()
            fx.reset_weights()
            if self.ff is not None:
                fx.take_floor_estimate(self.ff.state)
            fx.hold_adaptation(self._ff_ready_tick - self.tick)  # a cold model filter: not yet
            self._ff_gain = 0.0  # its force starts from zero and grows as it learns
        self.fx = fx
        if self._ff_target == 0.0 and self._ff_gain > 0.0 and ctrl is None:
            self._ff_gain = 0.0  # passive: no force at all, at once
        note = None
        if ctrl is not None:
            # Bumpless: the new controller starts from the force the actuators hold now and the
            # latest readings (sanitised: _last_y may be the driver's frame array, already
            # holding this tick's reading of a channel that just failed), in the steady state
            # of the sensor offsets where a quiet passive window measured them (else without:
            # the segment's notes say which).
            accel = self._sanitised(self._last_y, np.empty(N_CHANNELS))
            est = self.offsets.estimate
            ctrl.reset()
            ctrl.initialize(self._share.copy(), accel, None if est is None else est.offset_m_per_s2.copy())
            note = self.offsets.describe(self.tick)
        self.ctrl = ctrl
        self.mode = mode
        self._segment(note)

    def _set_mode(self, mode: str) -> dict:
        if mode not in ALL_MODES:
            raise CommandRejected(f"unknown mode {mode!r}; known: {', '.join(ALL_MODES)}")
        if self.supervisor.fault is not None:
            raise CommandRejected(f"fault latched ({self.supervisor.fault.code}): send fault-reset first")
        if self._stopping:
            raise CommandRejected("shutting down")
        if mode == self.mode:
            return {"mode": mode, "changed": False}
        ctrl = self._pick(self.bundle, mode)
        previous = self.mode
        self._switch(mode, ctrl)
        self._event("mode", f"{previous} -> {mode}")
        return {"mode": mode, "changed": True, "previous": previous}

    def _install(self, bundle: ControllerBundle) -> dict:
        if abs(bundle.rate_hz - self.settings.rate_hz) > 1e-9 * self.settings.rate_hz:
            raise CommandRejected(f"payload designed for {bundle.rate_hz} Hz, the loop runs at {self.settings.rate_hz} Hz")
        if self._stopping:
            raise CommandRejected("shutting down")
        ctrl = self._pick(bundle, self.mode)
        previous = self.bundle.name
        self.bundle = bundle
        self.limiter.set_limits(bundle.limits)
        self.supervisor.configure(bundle.supervisor)
        self._watchdog = TimingWatchdog(bundle.supervisor, self.period_s)
        self.supervisor.set_geometry(actuator_points(bundle))
        self._adopt_feedforward(bundle)
        self._switch(self.mode, ctrl)
        self._event("payload", f"{previous} -> {bundle.name} ({bundle.cfg.path}) in mode {self.mode}")
        return {"payload": bundle.name, "previous": previous, "mode": self.mode}

    def _reset_fault(self) -> dict:
        fault = self.supervisor.fault
        floor = self.supervisor.floor_failed
        self.supervisor.reset()
        if floor is not None:
            self._adopt_feedforward(self.bundle)
        was = self._faulted
        self._faulted = False
        if self.mode != "passive":  # pragma: no cover - a fault always leaves passive
            self._switch("passive", None)
        if was:
            self._event("fault-reset", f"cleared {fault.code if fault else 'fault'}; mode passive")
            self._segment(note="after fault reset")
        return {"cleared": None if fault is None else fault.to_dict(), "mode": self.mode}

    def _start_excitation(self, player: ExcitationPlayer) -> dict:
        if self.supervisor.fault is not None:
            raise CommandRejected(f"fault latched ({self.supervisor.fault.code}): send fault-reset first")
        if self._stopping:
            raise CommandRejected("shutting down")
        player.start_tick = self.tick
        self.excitation = player
        self._event("excitation", f"start {player.spec.kind} {player.spec.level_N:g} N on {player.columns}")
        self._segment()
        return {"excitation": player.spec.to_dict(), "mode": self.mode}

    def _stop_excitation(self) -> dict:
        if self.excitation is None:
            return {"stopped": False}
        self.excitation.stop()
        return {"stopped": True}

    def _attach_recorder(self, recorder: Recorder | None, note: str | None = None) -> Recorder | None:
        old = self.recorder
        self.recorder = self._adopt(recorder)
        if recorder is not None:
            recorder.new_segment(self._meta(note.format(tick=self.tick) if note else None))
        return old

    def _adopt(self, recorder: Recorder | None) -> Recorder | None:
        # Simulated time can wait for the writer; the wall clock cannot (see Recorder.push).
        if recorder is not None:
            recorder.lossless = isinstance(self.clock, SimClock)
        return recorder

    def _start_ramp(self, why: str) -> None:
        """Ramp the forces to zero within the ramp time of clock time (never longer than
        MAX_RAMP_TIME_S, whatever the settings say); a ramp already under way keeps its end."""
        if self.limiter.ramping:
            return
        self.limiter.start_ramp(min(self.supervisor.settings.ramp_time_s, MAX_RAMP_TIME_S), self.clock.now())
        self._ramp_began = (self.clock.now(), why)

    def _ramp_done(self, tick: int) -> None:
        """The forces reached zero: say how long it took, on the loop's clock."""
        began = self._ramp_began
        self._ramp_began = None
        if began is None:  # pragma: no cover - every ramp is started through _start_ramp
            return
        took = self.clock.now() - began[0]
        self.last_ramp = {"why": began[1], "took_s": took, "tick": tick,
                          "limit_s": min(self.supervisor.settings.ramp_time_s, MAX_RAMP_TIME_S)}
        self._event("forces-zero", f"forces at zero {took * 1e3:.1f} ms after {began[1]}")

    def _begin_stop(self, reason: str) -> None:
        if not self._stopping:
            self._stopping = True
            self.exit_reason = reason
            self.excitation = None
            self._start_ramp("the stop request")
            self._event("stop", f"{reason}: ramping forces to zero")

    def _enter_fault(self) -> None:
        self._faulted = True
        f = self.supervisor.fault
        assert f is not None  # called when the supervisor has latched a fault
        self._start_ramp(f"the {f.code} fault")
        previous = self.mode
        self.ctrl = None
        self._ff_gain = self._ff_target = 0.0
        self.mode = "passive"
        self.excitation = None
        self._event("fault", f"{f.code}: {f.message} (was {previous}; forces ramp to zero in "
                             f"{self.supervisor.settings.ramp_time_s * 1e3:g} ms)")
        self._segment()

    def _adopt_feedforward(self, bundle: ControllerBundle) -> None:
        """Run the payload's model feedforward filter if the driver has floor sensors.

        A payload swap hands the running filter's floor estimate over when the new filter has the
        same structure (same corners); otherwise the new one starts from rest and its force is
        not applied before it has settled (``settle_s``; status ``feedforward.warming_up``).
        """
        ff = bundle.feedforward.get("model") if self.driver.has_base_sensors else None
        old = self.ff
        if ff is not None:
            ff.reset()
            if old is not None and old is not ff and ff.same_structure(old):
                ff.load_state(old.state)
            elif old is not ff:
                self._ff_ready_tick = self.tick + int(round(getattr(ff, "settle_s", 0.0) / self.period_s))
        self.ff = ff
        self._ff_step = 1.0 / max(1.0, bundle.supervisor.feedforward_fade_s / self.period_s)

    def _lose_floor(self, tick: int) -> None:
        """A floor sensor failed (the supervisor says why): the filter stops, its force fades out
        over feedforward_fade_s from the last value it had, and a +ff mode carries on as its
        feedback mode alone. Never a fault of the table."""
        why = self.supervisor.floor_failed
        self.ff = None
        self.fx = None
        previous = self.mode
        if previous in FEEDFORWARD_MODES:
            self.mode = FEEDFORWARD_MODES[previous][0]
            self._ff_target = 0.0
            self._event("floor-lost", f"{why}: feedforward off, {previous} -> {self.mode} (feedback only; the "
                                      f"feedforward force fades out in {self.supervisor.settings.feedforward_fade_s:g} s)")
            self._segment(note=f"floor sensors lost: {why}")
        else:
            self._event("floor-lost", f"{why}: the +ff modes are unavailable until fault-reset")

    def _lose_channel(self, tick: int, t: float) -> int:
        sup = self.supervisor
        ch = int(np.flatnonzero(sup.bad)[0]) + 1
        if self.ctrl is not None:
            fb = FEEDFORWARD_MODES[self.mode][0] if self.mode in FEEDFORWARD_MODES else self.mode
            ctrl = self.bundle.fallbacks.get((fb, ch))
            if ctrl is None:
                sup.trip("sensor_lost", f"sensor {ch} lost and mode {self.mode} has no design without it", tick, t,
                         channel=ch)
                return FRAME_OK
            sup.ignore(ch)
            self._switch(self.mode, ctrl)
        else:
            sup.ignore(ch)
        self._event("sensor-lost", f"sensor {ch} lost: continuing in {self.mode} without it")
        self._segment(note=f"sensor {ch} lost")
        return FRAME_OK
