"""The loop's floor-feedforward stage: the model filter, the adaptive one, and the fade between modes.

The second stage of the loop's chain (feedback -> floor feedforward, whose adaptation step is
the FxLMS filter): avis.runtime.loop ticks it. The model filter (avis.controllers.feedforward)
runs on every tick a floor reading comes, whatever the mode, so its state tracks the floor; in a
``+fxlms`` mode the adaptive filter (avis.controllers.fxlms) takes its output's place. The mode
only decides whether the force is applied: its share fades linearly between 0 and 1 over
``feedforward_fade_s``, so neither entering nor leaving a ``+ff`` mode steps the force.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from avis.plant.geometry import N_CHANNELS

#: The stage kind whose filter runs on every tick (avis.runtime.stages.floor_feedforward).
MODEL = "model"


class FloorFeedforward:
    """State and per-tick work of the floor feedforward (one per loop).

    Parameters
    ----------
    check_floor : callable
        The supervisor's ``check_floor(base, tick, t)``: False when the floor readings are unusable.

    Attributes
    ----------
    ff : StepController or None
        The running model filter (None: no floor sensors, or the floor was lost).
    fx : FxlmsFeedforward or None
        The adaptive filter while its mode runs.
    gain : float
        The share of the feedforward force applied now, 0..1.
    target : float
        Where the share fades to (1 in a ``+ff`` mode, else 0).
    ready_tick : int
        Tick from which the model filter's start transient has decayed.
    """

    def __init__(self, check_floor: Callable[[Any, int, float], bool]) -> None:
        self._check_floor = check_floor  # the supervisor's check of the floor readings
        self.ff: Any = None
        self.fx: Any = None
        self.uff = np.zeros(N_CHANNELS)   # the filter's latest output [N]
        self._part = np.zeros(N_CHANNELS)
        self._applied = self._part        # the feedforward force added this tick (uff or _part)
        self._sum = np.zeros(N_CHANNELS)
        self.gain = 0.0
        self.target = 0.0
        self.step_per_tick = 1.0
        self.ready_tick = 0

    # ---------------------------------------------------------------- per tick
    def sense(self, frame: Any, plate_clean: bool, tick: int, t: float) -> bool:
        """Step the filters on this tick's floor reading; False when the floor sensors failed.

        Parameters
        ----------
        frame : SensorFrame
            This tick's frame (not stale).
        plate_clean : bool
            The plate's readings are clean (the adaptive filter adapts on them only).
        tick : int
        t : float
            Loop time [s].
        """
        base = frame.base_accel_m_per_s2
        if not self._check_floor(base, tick, t):
            return False
        self.uff = self.ff.step(base)
        fx = self.fx
        if fx is not None:
            # adapts on the plate's latest (clean) readings; not on a bad frame's
            self.uff = fx.step(base, frame.accel_m_per_s2 if plate_clean else None)
        return True

    def add(self, v: np.ndarray, tick: int) -> np.ndarray:
        """``v`` plus the applied share of the feedforward force [N] (``v`` itself at share 0)."""
        g = self.gain
        if g != self.target:
            g = self._fade(tick)
        if g > 0.0:
            part = self.uff
            if g != 1.0:
                part = np.multiply(part, g, out=self._part)
            self._applied = part
            np.add(v, part, out=self._sum)
            return self._sum
        return v

    def remove(self, share: np.ndarray) -> None:
        """Take the feedforward's part out of the applied force (the feedback's own, anti-windup)."""
        if self.gain > 0.0:
            share -= self._applied

    def _fade(self, tick: int) -> float:
        """One step of the share towards its target (linear, feedforward_fade_s); a fade-in waits
        until the filter has settled."""
        g, target = self.gain, self.target
        if target > g and tick < self.ready_tick:
            return g
        g = min(target, g + self.step_per_tick) if target > g else max(target, g - self.step_per_tick)
        self.gain = g
        return g

    # ---------------------------------------------------------------- between ticks
    def adopt(self, bundle: Any, has_base_sensors: bool, tick: int, period_s: float) -> None:
        """Run the payload's model filter if the driver has floor sensors.

        A payload swap hands the running filter's floor estimate over when the new filter has the
        same structure (same corners); otherwise the new one starts from rest and its force is
        not applied before it has settled (``settle_s``; status ``feedforward.warming_up``).
        """
        ff = bundle.feedforward.get(MODEL) if has_base_sensors else None
        old = self.ff
        if ff is not None:
            ff.reset()
            if old is not None and old is not ff and ff.same_structure(old):
                ff.load_state(old.state)
            elif old is not ff:
                self.ready_tick = tick + int(round(getattr(ff, "settle_s", 0.0) / period_s))
        self.ff = ff
        self.step_per_tick = 1.0 / max(1.0, bundle.supervisor.feedforward_fade_s / period_s)

    def switch(self, applied: bool, adaptive: Any, passive: bool, tick: int) -> None:
        """Enter a mode: fade the force in (``applied``) or out; ``adaptive`` is the mode's adaptive
        filter (None for none), started here from zero weights; ``passive``: no force at all."""
        self.target = 1.0 if applied else 0.0
        fx = adaptive
        if fx is not None and fx is not self.fx:
            # The adaptive filter starts from the running model filter's floor estimate (so it
            # needs no settling of its own) and from zero weights: it learns them here.
            fx.reset()
            fx.reset_weights()
            if self.ff is not None:
                fx.take_floor_estimate(self.ff.state)
            fx.hold_adaptation(self.ready_tick - tick)  # a cold model filter: not yet
            self.gain = 0.0  # its force starts from zero and grows as it learns
        self.fx = fx
        if self.target == 0.0 and self.gain > 0.0 and passive:
            self.gain = 0.0  # passive: no force at all, at once

    def stop(self) -> None:
        """A fault: no feedforward force from now on."""
        self.gain = self.target = 0.0

    def lose_floor(self) -> None:
        """The floor sensors failed: the filters stop and the force fades out from its last value."""
        self.ff = None
        self.fx = None
        self.target = 0.0

    def status(self, floor_failed: Any, tick: int, period_s: float) -> dict:
        """The ``feedforward`` block of the loop's status."""
        return {"running": self.ff is not None, "applied_share": self.gain,
                "adaptive_weights": None if self.fx is None else self.fx.weights.tolist(),
                "warming_up_s": max(0.0, (self.ready_tick - tick) * period_s) if self.ff is not None else None,
                "floor_failed": floor_failed}
