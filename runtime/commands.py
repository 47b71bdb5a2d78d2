"""What the control loop does between two ticks: the requests of other threads (mode, payload
swap, fault reset, excitation, recording, stop) and the loop's own transitions (fault, lost
sensor, lost floor), each run on the loop thread at a tick boundary.

Every function here takes the :class:`~avis.runtime.loop.ControlLoop` whose state it changes as
its first argument (the loop owns all of its state; nothing here keeps any). Other threads call
the loop's public request methods, which only queue one of these functions and return a Future:
nothing here runs inside a tick, so a mode change or a payload swap always happens between two
ticks.
"""
from __future__ import annotations

import dataclasses
import queue
from typing import TYPE_CHECKING

import numpy as np

from avis.config.schema_runtime import MAX_RAMP_TIME_S
from avis.controllers.step import StepControllerLike
from avis.errors import AvisError
from avis.jsonable import to_jsonable
from avis.plant import actuator_points_m
from avis.plant.geometry import N_CHANNELS

from avis.runtime.bundle import ControllerBundle
from avis.runtime.clock import SimClock
from avis.runtime.excitation import ExcitationPlayer
from avis.runtime.modes import PASSIVE, modes
from avis.runtime.recorder import Recorder
from avis.runtime.stats import TimingWatchdog
from avis.runtime.supervisor import FRAME_OK

if TYPE_CHECKING:
    from avis.runtime.loop import ControlLoop


class CommandRejected(AvisError):
    """A request the loop cannot carry out in its present state; the message says why."""


def actuator_points(bundle: ControllerBundle) -> np.ndarray:
    """The actuators' points on the plate [m] from the payload's geometry."""
    g = bundle.cfg.section("geometry")
    return actuator_points_m(g["L1_m"], g["L2_m"], g["a_m"])


def drain(loop: "ControlLoop") -> None:
    """Run every queued request; each one's result or exception goes into its Future."""
    while True:
        try:
            fn, fut = loop.queue.get_nowait()
        except queue.Empty:
            return
        try:
            result = fn()
        except Exception as exc:
            fut.set_exception(exc)
        else:
            fut.set_result(result)


def event(loop: "ControlLoop", kind: str, message: str) -> None:
    """Add an event to the loop's list (kept, shown in the status)."""
    loop.event_n += 1
    loop.events.append({"n": loop.event_n, "tick": loop.tick, "t_s": loop.tick * loop.period_s, "kind": kind,
                        "message": message})


def meta(loop: "ControlLoop", note: str | None = None) -> dict:
    """A recording segment's sidecar metadata for what the loop runs now."""
    closed = loop.ctrl is not None
    ex = loop.excitation
    excitation: list[str] = []
    if ex is not None:
        excitation = ex.columns if closed else [f"u{c}" for c in ex.spec.channels]
    notes = [f"avis runtime, driver {loop.driver.name}"]
    if ex is not None:
        notes.append(f"excitation {ex.spec.kind} {ex.spec.level_N:g} N on {ex.columns}")
    if loop.supervisor.any_ignored:
        notes.append("sensors ignored: " + ", ".join(str(i + 1) for i in np.flatnonzero(loop.supervisor.ignored)))
    if loop.supervisor.fault is not None:
        f = loop.supervisor.fault
        notes.append(f"fault {f.code}: {f.message}")
    if note:
        notes.append(note)
    # The plan says what was injected (identify picks its estimator from it) and the payload's
    # parameters travel with the data, so a recording identifies without the file it came from.
    return {"mode": "closed_loop" if closed else "open_loop", "controller": loop.mode if closed else None,
            "excitation": excitation, "payload": loop.bundle.name, "notes": "; ".join(notes),
            "runtime_mode": loop.mode, "config": loop.bundle.cfg.path,
            "excitation_plan": None if ex is None else ex.plan(),
            "payload_parameters": to_jsonable(dataclasses.asdict(loop.bundle.cfg.table))}


def segment(loop: "ControlLoop", note: str | None = None) -> None:
    """Start a new recording segment (every deliberate change passes here)."""
    loop.supervisor.hold_off()
    if loop.recorder is not None:
        loop.recorder.new_segment(meta(loop, note))


def pick(loop: "ControlLoop", bundle: ControllerBundle, name: str) -> StepControllerLike | None:
    """The feedback controller mode ``name`` runs with ``bundle`` (None: passive).

    Raises
    ------
    CommandRejected
        When the mode is not available (with the reason).
    """
    m = modes().get(name)
    if m is None:
        raise CommandRejected(f"mode {name} is not available for payload {bundle.name}: no such design")
    if m.design is None:
        return None
    if m.stage is not None:
        stage = m.stage
        if name in bundle.errors:
            raise CommandRejected(f"mode {name} is not available for payload {bundle.name}: {bundle.errors[name]}")
        if not loop.driver.has_base_sensors:
            raise CommandRejected(f"mode {name} needs floor sensors; driver {loop.driver.name} has none")
        if loop.supervisor.floor_failed is not None:
            raise CommandRejected(f"mode {name}: floor sensors not usable ({loop.supervisor.floor_failed}); "
                                  "send fault-reset once they are repaired")
        if stage.kind not in bundle.feedforward:
            raise CommandRejected(f"mode {name} is not available for payload {bundle.name}: no {stage.kind} "
                                  "feedforward")
        if stage.adaptive and loop.floor.gain > 0.0 and bundle.feedforward.get(stage.kind) is not loop.floor.fx:
            # It learns from zero: taking over from the model feedforward's force would step it.
            raise CommandRejected(f"mode {name} starts its feedforward from zero: switch to {m.design} first and "
                                  f"wait {loop.supervisor.settings.feedforward_fade_s:g} s for the model "
                                  "feedforward to fade out")
    fb = m.design
    lost = np.flatnonzero(loop.supervisor.ignored)
    if lost.size:
        ctrl = bundle.fallbacks.get((fb, int(lost[0]) + 1))
        if ctrl is None:
            raise CommandRejected(f"mode {fb} has no design without sensor {int(lost[0]) + 1}")
        return ctrl
    if fb not in bundle.controllers:
        raise CommandRejected(f"mode {fb} is not available for payload {bundle.name}: "
                              f"{bundle.errors.get(fb, 'no such design')}")
    return bundle.controllers[fb]


def switch(loop: "ControlLoop", name: str, ctrl: StepControllerLike | None) -> None:
    """Run mode ``name`` with feedback ``ctrl`` from the next tick on (bumpless)."""
    m = modes().get(name)
    stage = None if m is None else m.stage
    adaptive = loop.bundle.feedforward.get(stage.kind) if stage is not None and stage.adaptive else None
    loop.floor.switch(stage is not None, adaptive, ctrl is None, loop.tick)
    note = None
    old = loop.ctrl
    if old is not None and old is not ctrl:
        old.deactivate()
    if ctrl is not None:
        # Bumpless: the new controller starts from the force the actuators hold now and the
        # latest readings (sanitised: last_y may be the driver's frame array, already holding
        # this tick's reading of a channel that just failed), in the steady state of the sensor
        # offsets where a quiet passive window measured them (else without: the segment's
        # notes say which).
        accel = loop.sanitised(loop.last_y, np.empty(N_CHANNELS))
        est = loop.offsets.estimate
        ctrl.activate(loop.share.copy(), accel, None if est is None else est.offset_m_per_s2.copy())
        note = loop.offsets.describe(loop.tick)
    loop.ctrl = ctrl
    loop.mode = name
    segment(loop, note)


def set_mode(loop: "ControlLoop", name: str) -> dict:
    """Switch to mode ``name`` (refused in a fault, while stopping, or when not available)."""
    known = modes()
    if name not in known:
        raise CommandRejected(f"unknown mode {name!r}; known: {', '.join(known)}")
    if loop.supervisor.fault is not None:
        raise CommandRejected(f"fault latched ({loop.supervisor.fault.code}): send fault-reset first")
    if loop.stopping:
        raise CommandRejected("shutting down")
    if name == loop.mode:
        return {"mode": name, "changed": False}
    ctrl = pick(loop, loop.bundle, name)
    previous = loop.mode
    switch(loop, name, ctrl)
    event(loop, "mode", f"{previous} -> {name}")
    return {"mode": name, "changed": True, "previous": previous}


def install(loop: "ControlLoop", bundle: ControllerBundle) -> dict:
    """Swap to a prepared payload, keeping the mode."""
    if abs(bundle.rate_hz - loop.settings.rate_hz) > 1e-9 * loop.settings.rate_hz:
        raise CommandRejected(f"payload designed for {bundle.rate_hz} Hz, the loop runs at {loop.settings.rate_hz} Hz")
    if loop.stopping:
        raise CommandRejected("shutting down")
    ctrl = pick(loop, bundle, loop.mode)
    previous = loop.bundle.name
    loop.bundle = bundle
    loop.limiter.set_limits(bundle.limits)
    loop.supervisor.configure(bundle.supervisor)
    loop.watchdog = TimingWatchdog(bundle.supervisor, loop.period_s)
    loop.supervisor.set_geometry(actuator_points(bundle))
    adopt_feedforward(loop, bundle)
    switch(loop, loop.mode, ctrl)
    event(loop, "payload", f"{previous} -> {bundle.name} ({bundle.cfg.path}) in mode {loop.mode}")
    return {"payload": bundle.name, "previous": previous, "mode": loop.mode}


def reset_fault(loop: "ControlLoop") -> dict:
    """Clear a latched fault (and a lost floor); the loop stays passive."""
    fault = loop.supervisor.fault
    floor = loop.supervisor.floor_failed
    loop.supervisor.reset()
    if floor is not None:
        adopt_feedforward(loop, loop.bundle)
    was = loop.faulted
    loop.faulted = False
    if loop.mode != PASSIVE:  # pragma: no cover - a fault always leaves passive
        switch(loop, PASSIVE, None)
    if was:
        event(loop, "fault-reset", f"cleared {fault.code if fault else 'fault'}; mode passive")
        segment(loop, note="after fault reset")
    return {"cleared": None if fault is None else fault.to_dict(), "mode": loop.mode}


def start_excitation(loop: "ControlLoop", player: ExcitationPlayer) -> dict:
    """Play ``player`` from the next tick on (on top of the controller, or open loop)."""
    if loop.supervisor.fault is not None:
        raise CommandRejected(f"fault latched ({loop.supervisor.fault.code}): send fault-reset first")
    if loop.stopping:
        raise CommandRejected("shutting down")
    limit = loop.limiter.force_limit_N
    if player.peak_N > limit and not player.spec.saturate:
        # Accepted, it would clip at once and latch a saturation fault: refuse it with the
        # level that fits instead (the controller's own force comes on top of this peak).
        fits = player.spec.level_N * limit / player.peak_N
        raise CommandRejected(f"the excitation's peak {player.peak_N:.3g} N exceeds the payload's force limit "
                              f"{limit:g} N ({loop.bundle.name}): give level_N below {fits:.3g} N "
                              "(saturate true only for a deliberate fault injection)")
    player.start_tick = loop.tick
    loop.excitation = player
    event(loop, "excitation", f"start {player.spec.kind} {player.spec.level_N:g} N on {player.columns}")
    segment(loop)
    return {"excitation": player.spec.to_dict(), "mode": loop.mode}


def excitation_done(loop: "ControlLoop") -> None:
    """The excitation has played out (on the loop's own tick): a new segment without it."""
    loop.excitation = None
    event(loop, "excitation", "excitation finished")
    segment(loop)


def stop_excitation(loop: "ControlLoop") -> dict:
    """End the excitation (it fades out as its spec says)."""
    if loop.excitation is None:
        return {"stopped": False}
    loop.excitation.stop()
    return {"stopped": True}


def attach_recorder(loop: "ControlLoop", recorder: Recorder | None, note: str | None = None) -> Recorder | None:
    """Record into ``recorder`` from now on (None: stop); returns the previous one."""
    old = loop.recorder
    loop.recorder = adopt_recorder(loop, recorder)
    if recorder is not None:
        recorder.new_segment(meta(loop, note.format(tick=loop.tick) if note else None))
    return old


def adopt_recorder(loop: "ControlLoop", recorder: Recorder | None) -> Recorder | None:
    """``recorder``, lossless on a simulated clock (simulated time can wait for the writer; the
    wall clock cannot, see Recorder.push)."""
    if recorder is not None:
        recorder.lossless = isinstance(loop.clock, SimClock)
    return recorder


def start_ramp(loop: "ControlLoop", why: str) -> None:
    """Ramp the forces to zero within the ramp time of clock time (never longer than
    MAX_RAMP_TIME_S, whatever the settings say); a ramp already under way keeps its end."""
    if loop.limiter.ramping:
        return
    loop.limiter.start_ramp(min(loop.supervisor.settings.ramp_time_s, MAX_RAMP_TIME_S), loop.clock.now())
    loop.ramp_began = (loop.clock.now(), why)


def ramp_done(loop: "ControlLoop", tick: int) -> None:
    """The forces reached zero: say how long it took, on the loop's clock."""
    began = loop.ramp_began
    loop.ramp_began = None
    if began is None:  # pragma: no cover - every ramp is started through start_ramp
        return
    took = loop.clock.now() - began[0]
    loop.last_ramp = {"why": began[1], "took_s": took, "tick": tick,
                      "limit_s": min(loop.supervisor.settings.ramp_time_s, MAX_RAMP_TIME_S)}
    event(loop, "forces-zero", f"forces at zero {took * 1e3:.1f} ms after {began[1]}")


def begin_stop(loop: "ControlLoop", reason: str) -> None:
    """Ramp the forces to zero, then leave the run loop."""
    if not loop.stopping:
        loop.stopping = True
        loop.exit_reason = reason
        loop.excitation = None
        start_ramp(loop, "the stop request")
        event(loop, "stop", f"{reason}: ramping forces to zero")


def enter_fault(loop: "ControlLoop") -> None:
    """The supervisor latched a fault: controller off, forces ramp to zero, mode passive."""
    loop.faulted = True
    f = loop.supervisor.fault
    assert f is not None  # called when the supervisor has latched a fault
    start_ramp(loop, f"the {f.code} fault")
    previous = loop.mode
    if loop.ctrl is not None:
        loop.ctrl.deactivate()
    loop.ctrl = None
    loop.floor.stop()
    loop.mode = PASSIVE
    loop.excitation = None
    event(loop, "fault", f"{f.code}: {f.message} (was {previous}; forces ramp to zero in "
                         f"{loop.supervisor.settings.ramp_time_s * 1e3:g} ms)")
    segment(loop)


def adopt_feedforward(loop: "ControlLoop", bundle: ControllerBundle) -> None:
    """Run the payload's model feedforward filter if the driver has floor sensors."""
    loop.floor.adopt(bundle, loop.driver.has_base_sensors, loop.tick, loop.period_s)


def lose_floor(loop: "ControlLoop", tick: int) -> None:
    """A floor sensor failed (the supervisor says why): the filter stops, its force fades out
    over feedforward_fade_s from the last value it had, and a +ff mode carries on as its
    feedback mode alone. Never a fault of the table."""
    why = loop.supervisor.floor_failed
    loop.floor.lose_floor()
    previous = loop.mode
    m = modes().get(previous)
    if m is not None and m.stage is not None:
        loop.mode = m.feedback_mode
        event(loop, "floor-lost", f"{why}: feedforward off, {previous} -> {loop.mode} (feedback only; the "
                                  f"feedforward force fades out in {loop.supervisor.settings.feedforward_fade_s:g} s)")
        segment(loop, note=f"floor sensors lost: {why}")
    else:
        event(loop, "floor-lost", f"{why}: the +ff modes are unavailable until fault-reset")


def lose_channel(loop: "ControlLoop", tick: int, t: float) -> int:
    """A plate sensor failed: carry on with the design that does without it, or trip."""
    sup = loop.supervisor
    ch = int(np.flatnonzero(sup.bad)[0]) + 1
    if loop.ctrl is not None:
        m = modes().get(loop.mode)
        fb = m.feedback_mode if m is not None else loop.mode
        ctrl = loop.bundle.fallbacks.get((fb, ch))
        if ctrl is None:
            sup.trip("sensor_lost", f"sensor {ch} lost and mode {loop.mode} has no design without it", tick, t,
                     channel=ch)
            return FRAME_OK
        sup.ignore(ch)
        switch(loop, loop.mode, ctrl)
    else:
        sup.ignore(ch)
    event(loop, "sensor-lost", f"sensor {ch} lost: continuing in {loop.mode} without it")
    segment(loop, note=f"sensor {ch} lost")
    return FRAME_OK

