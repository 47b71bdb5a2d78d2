"""The safety supervisor: checks every sensor frame and every force command, latches faults.

Per frame: link faults, sequence (fresh, no gaps, not reordered), per channel finite / valid /
in range / not frozen, and the rigid-body consistency of the four collocated sensors. Four
sensors over-determine the three rigid-body coordinates (z_c, phi_x, phi_y); the residual of
the least-squares fit lies along the twist vector w (seed eq. 4, seed-notes item 5), and
|y|^2 = |rigid part|^2 + (w . y)^2 because w is orthogonal to every rigid motion, so one dot
product per tick splits the reading into rigid and non-rigid energy.

Per frame, separately, the floor sensors b1..b4 the feedforward reads (:meth:`Supervisor.check_floor`):
present, finite, in range, not stuck. A failed floor sensor is never a fault of the table: it
latches :attr:`Supervisor.floor_failed` (the reason) and the loop carries on with feedback only.

Per command: sustained saturation, and a force envelope that keeps growing (an unstable loop),
both seen before the limiter clips the request.

A fault latches: :attr:`Supervisor.fault` stays set (the loop ramps forces to zero and keeps
running, reading sensors and serving status) until :meth:`Supervisor.reset` is called on an
explicit request. The supervisor only decides; the loop acts.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass

import numpy as np

from avis.plant.geometry import N_CHANNELS

from avis.drivers.base import LinkFault, SensorFrame
from avis.plant import actuator_points_m, twist_residual_vector

from avis.runtime.settings import SupervisorSettings


# check_frame results
FRAME_OK = 0  #: a new frame, every channel usable
FRAME_STALE = 1  #: no new data this tick (the loop holds its output)
FRAME_CHANNELS = 2  #: a new frame, but some channels are unusable (see ``bad``)
FRAME_FAULT = 3  #: the supervisor tripped

_HOLD_FAULTS = LinkFault.MISSING | LinkFault.STALE | LinkFault.TIMEOUT


@dataclass(frozen=True)
class Fault:
    """Why the supervisor tripped.

    Attributes
    ----------
    code : str
        Short machine-readable name (``sensor_nonfinite``, ``frame_stale``, ``saturation``, ...).
    message : str
        What happened, for a person.
    tick : int
        Loop tick at which it was detected.
    t_s : float
        Loop time [s] at detection.
    channel : int or None
        Sensor / actuator number 1..4 when one channel is to blame.
    """

    code: str
    message: str
    tick: int
    t_s: float
    channel: int | None = None

    def to_dict(self) -> dict:
        return asdict(self)


class Supervisor:
    """Frame and command checks with a latched fault.

    Parameters
    ----------
    settings : SupervisorSettings
    period_s : float
        Loop period [s].
    actuator_points : ndarray, shape (4, 2), optional
        Where the collocated sensors sit [m]; the seed's layout by default.
    """

    def __init__(self, settings: SupervisorSettings, period_s: float,
                 actuator_points: np.ndarray | None = None) -> None:
        self.period_s = float(period_s)
        pts = actuator_points if actuator_points is not None else actuator_points_m(0.348, 0.300, 0.055)
        self.set_geometry(pts)
        self.fault: Fault | None = None
        self.history: deque[Fault] = deque(maxlen=32)
        self.faults_total = 0
        self.ignored = np.zeros(N_CHANNELS, dtype=bool)  # channels the running controller does not use
        self.any_ignored = False  # ignored.any(), kept as a plain bool for the hot path
        self.bad = np.zeros(N_CHANNELS, dtype=bool)  # channels found unusable by the last check
        # The per-frame checks work on plain Python floats (a.tolist() once): on four values
        # each numpy call costs ~0.5-1 us of overhead, a float comparison ~30 ns.
        self._prev: list[float] = [0.0] * N_CHANNELS  # (the repeat counters are set by reset())
        self.configure(settings)
        self.reset()

    def set_geometry(self, actuator_points: np.ndarray) -> None:
        """Sensor positions changed (payload swap with another geometry)."""
        self._wl = tuple(twist_residual_vector(actuator_points).tolist())  # floats for the hot path

    def configure(self, settings: SupervisorSettings) -> None:
        """New settings (payload swap); detector state is kept."""
        self.settings = s = settings
        self._range = s.range_fraction * s.sensor_range_m_per_s2
        self._sat_ticks_limit = max(1, int(round(s.saturation_time_s / self.period_s)))
        self._window_ticks = max(1, int(round(s.growth_window_s / self.period_s)))
        # Peak-hold envelope of the controller's force, decaying with a 1 s time constant: a
        # steady oscillation (down to ~2 Hz) keeps it nearly flat between its peaks, a growing
        # one raises it; the detector compares it with its value growth_windows windows ago.
        self._env_decay = math.exp(-self.period_s / 1.0)
        self._growth_ratio = s.growth_factor ** s.growth_windows
        self._holdoff_ticks = max(1, int(round(0.25 / self.period_s)))
        self._floor_range = s.range_fraction * s.sensor_range_m_per_s2
        self._twist_alpha = min(1.0, self.period_s / s.twist_time_constant_s)
        self._twist_limit2 = s.twist_limit_m_per_s2 ** 2
        self._twist_ratio2 = s.twist_ratio ** 2

    def ignore(self, channel: int) -> None:
        """Stop checking sensor ``channel`` (1..4): the running controller does not use it."""
        self.ignored[channel - 1] = True
        self.any_ignored = True

    def reset(self) -> None:
        """Clear the latched fault, the ignored channels and every detector (explicit fault-reset)."""
        self.fault = None
        self.ignored[:] = False
        self.any_ignored = False
        self.bad[:] = False
        self._bad_set = False  # bad may hold True entries (cleared lazily on the next good frame)
        self._last_seq: int | None = None
        self._stale = 0
        self._repeats = [0] * N_CHANNELS
        self._any_repeats = False
        self._have_prev = False
        self._sat_ticks = 0
        self._env = 0.0
        # Two horizons of growth_windows windows each (check() compares them).
        self._env_hist: deque[float] = deque(maxlen=2 * self.settings.growth_windows)
        self._holdoff = self._holdoff_ticks
        self._window_left = self._window_ticks
        self._twist2 = 0.0
        self._rigid2 = 0.0
        self.floor_failed: str | None = None  # why the floor sensors are not used (latched)
        self.floor_failed_channel: int | None = None
        self._floor_prev: list[float] | None = None
        self._floor_reps = [0] * N_CHANNELS

    # ------------------------------------------------------------------------------------
    def trip(self, code: str, message: str, tick: int, t_s: float, channel: int | None = None) -> Fault:
        """Latch a fault (the first one wins; later ones are counted but do not overwrite it)."""
        fault = Fault(code, message, tick, t_s, channel)
        self.faults_total += 1
        self.history.append(fault)
        if self.fault is None:
            self.fault = fault
        return fault

    def frame_missing(self, tick: int, t_s: float, why: str) -> int:
        """The driver produced no frame this tick (timeout or read error)."""
        self._stale += 1
        if self._stale >= self.settings.stale_ticks:
            self.trip("frame_stale", f"no sensor frame for {self._stale} ticks ({why})", tick, t_s)
            return FRAME_FAULT
        return FRAME_STALE

    def check_frame(self, frame: SensorFrame, tick: int, t_s: float) -> int:
        """Check one frame; returns FRAME_OK, FRAME_STALE, FRAME_CHANNELS or FRAME_FAULT."""
        s = self.settings
        lf = frame.link_faults
        hold = False
        if lf != 0:  # (IntFlag operators run Python code; only on this rare path)
            if lf & ~_HOLD_FAULTS:
                self.trip("link", f"driver reported link fault {LinkFault(lf)!r} (seq {frame.seq})", tick, t_s)
                return FRAME_FAULT
            hold = True
        seq = frame.seq
        last = self._last_seq
        if last is not None:
            if seq == last or hold:
                return self.frame_missing(tick, t_s, f"sequence number stuck at {seq}" if seq == last
                                          else f"link {LinkFault(lf & _HOLD_FAULTS)!r}")
            gap = seq - last
            if gap < 0:
                self.trip("sequence", f"sequence number went backwards ({last} -> {seq})", tick, t_s)
                return FRAME_FAULT
            if gap > s.max_seq_gap:
                self.trip("sequence", f"sequence jumped {last} -> {seq}: {gap - 1} frames lost", tick, t_s)
                return FRAME_FAULT
        self._last_seq = seq
        self._stale = 0

        a = frame.accel_m_per_s2
        bad = self.bad
        vals = a.tolist()
        y0, y1, y2, y3 = vals
        r = self._range
        # One chained comparison per channel finds out-of-range and NaN alike (NaN compares False).
        in_range = -r <= y0 <= r and -r <= y1 <= r and -r <= y2 <= r and -r <= y3 <= r
        valid = False not in frame.valid.tolist()
        frozen = False
        if s.freeze_ticks and self._have_prev:
            p0, p1, p2, p3 = self._prev
            if y0 == p0 or y1 == p1 or y2 == p2 or y3 == p3:
                # A channel repeated its value: count repeats per channel (reset where it changed).
                reps = [n + 1 if v == p else 0 for n, v, p in zip(self._repeats, vals, self._prev)]
                self._repeats = reps
                self._any_repeats = True
                frozen = max(reps) >= s.freeze_ticks - 1
            elif self._any_repeats:
                self._repeats = [0] * N_CHANNELS
                self._any_repeats = False
        self._prev = vals
        self._have_prev = True
        if not in_range or not valid or frozen:
            # Slow path (numpy is fine here): find which channels, say why.
            self._bad_set = True
            np.logical_not(frame.valid, out=bad)
            bad |= ~(np.abs(a) <= r)  # NaN compares False, so it lands here too
            if s.freeze_ticks:
                bad |= np.asarray(self._repeats) >= s.freeze_ticks - 1
            bad &= ~self.ignored
            if bad.any():
                if s.sensor_fallback and int(bad.sum()) == 1 and not self.any_ignored:
                    return FRAME_CHANNELS
                ch = int(np.flatnonzero(bad)[0])
                self.trip(*self._channel_reason(frame, ch), tick=tick, t_s=t_s, channel=ch + 1)
                return FRAME_FAULT
        elif self._bad_set:
            bad[:] = False
            self._bad_set = False

        if not self.any_ignored:
            # Rigid-body consistency: energy off the rigid-body subspace, averaged (seed eq. 4).
            w0, w1, w2, w3 = self._wl
            tw = w0 * y0 + w1 * y1 + w2 * y2 + w3 * y3
            tw2 = tw * tw
            total2 = y0 * y0 + y1 * y1 + y2 * y2 + y3 * y3
            al = self._twist_alpha
            self._twist2 += al * (tw2 - self._twist2)
            self._rigid2 += al * (total2 - tw2 - self._rigid2)
            if self._twist2 > self._twist_limit2 and self._twist2 > self._twist_ratio2 * self._rigid2:
                self.trip("sensor_inconsistent",
                          f"the four sensors disagree with rigid-body motion: twist residual "
                          f"{math.sqrt(self._twist2):.3g} m/s^2 rms against {math.sqrt(max(self._rigid2, 0.0)):.3g} "
                          f"rigid (a sensor is wrong or the plate flexes)", tick, t_s)
                return FRAME_FAULT
        return FRAME_OK

    def check_floor(self, base: np.ndarray | None, tick: int, t_s: float) -> bool:
        """Check one frame's floor readings; False (and :attr:`floor_failed` set) when unusable.

        Unusable: no floor readings at all, a non-finite value, a value beyond ``range_fraction``
        of the sensor range (out of range, or clipped at full scale), or a channel repeating
        its value for ``freeze_ticks`` readings (stuck, or the floor frame stopped updating).
        Once failed, the floor stays failed until :meth:`reset`.
        """
        if self.floor_failed is not None:
            return False
        if base is None:
            return self._floor_fail("the driver delivers no floor readings", None)
        vals = base.tolist()
        b0, b1, b2, b3 = vals
        r = self._floor_range
        if not (-r <= b0 <= r and -r <= b1 <= r and -r <= b2 <= r and -r <= b3 <= r):
            ch = next(i for i, v in enumerate(vals) if not -r <= v <= r)
            v = vals[ch]
            why = f"reads {v}" if not math.isfinite(v) else f"reads {v:.4g} m/s^2, beyond {r:.4g}"
            return self._floor_fail(f"floor sensor {ch + 1} {why}", ch + 1)
        prev = self._floor_prev
        n = self.settings.freeze_ticks
        if n and prev is not None:
            p0, p1, p2, p3 = prev
            if b0 == p0 or b1 == p1 or b2 == p2 or b3 == p3:
                reps = [k + 1 if v == p else 0 for k, v, p in zip(self._floor_reps, vals, prev)]
                self._floor_reps = reps
                worst = max(reps)
                if worst >= n - 1:
                    if min(reps) >= n - 1:
                        return self._floor_fail(f"the floor readings stopped updating (all four repeated their "
                                                f"values for {min(reps) + 1} readings)", None)
                    ch = reps.index(worst)
                    return self._floor_fail(f"floor sensor {ch + 1} repeated {vals[ch]!r} for {worst + 1} "
                                            f"readings", ch + 1)
            elif self._floor_reps != [0, 0, 0, 0]:
                self._floor_reps = [0] * N_CHANNELS
        self._floor_prev = vals
        return True

    def _floor_fail(self, why: str, channel: int | None) -> bool:
        self.floor_failed = why
        self.floor_failed_channel = channel
        return False

    def _channel_reason(self, frame: SensorFrame, ch: int) -> tuple[str, str]:
        v = float(frame.accel_m_per_s2[ch])
        if not frame.valid[ch]:
            return "sensor_invalid", f"sensor {ch + 1} marked invalid by the driver"
        if not math.isfinite(v):
            return "sensor_nonfinite", f"sensor {ch + 1} reads {v}"
        if abs(v) > self._range:
            return "sensor_range", (f"sensor {ch + 1} reads {v:.4g} m/s^2, beyond {self._range:.4g} "
                                    f"({self.settings.range_fraction:g} of its range)")
        return "sensor_frozen", f"sensor {ch + 1} repeated {v!r} for {self._repeats[ch] + 1} readings"

    def hold_off(self) -> None:
        """Something changed on purpose (mode, payload, excitation): the force may rise quickly
        for a moment, so the growth detector waits 0.25 s (saturation is still checked)."""
        self._holdoff = self._holdoff_ticks
        self._env_hist.clear()

    def check_command(self, ctrl_peak_N: float, saturated: bool, force_limit_N: float,
                      tick: int, t_s: float) -> bool:
        """Check this tick's command (before limiting); False when tripped.

        Parameters
        ----------
        ctrl_peak_N : float
            Largest |force| the controller asked for [N] (without injected excitation).
        saturated : bool
            The total request (controller + excitation) exceeded the force limit.
        force_limit_N : float
        """
        s = self.settings
        if not ctrl_peak_N < math.inf:
            self.trip("controller_nonfinite", f"controller output is {ctrl_peak_N}", tick, t_s)
            return False
        if saturated:
            self._sat_ticks += 1
            if self._sat_ticks >= self._sat_ticks_limit:
                self.trip("saturation", f"forces saturated at {force_limit_N:g} N for "
                          f"{self._sat_ticks * self.period_s * 1e3:.1f} ms", tick, t_s)
                return False
        else:
            self._sat_ticks = 0
        env = self._env * self._env_decay
        self._env = env = ctrl_peak_N if ctrl_peak_N > env else env
        if self._holdoff > 0:
            self._holdoff -= 1
            return True
        self._window_left -= 1
        if self._window_left <= 0:
            self._window_left = self._window_ticks
            hist = self._env_hist
            # An unstable loop grows exponentially, at the same rate horizon after horizon; a
            # burst of floor motion (or the force building up as the floor starts, 0.8 s in at
            # 0.1 m/s^2 rms) raises the peak-hold envelope once, then it decays. So the growth
            # must hold over two successive horizons, not one.
            # (The middle of the history, not growth_windows: a payload swap keeps the history.)
            mid = hist[len(hist) // 2] if len(hist) == hist.maxlen else 0.0
            if len(hist) == hist.maxlen and env > s.growth_floor_fraction * force_limit_N \
                    and env > self._growth_ratio * mid and mid > self._growth_ratio * hist[0]:
                self.trip("oscillation", f"controller force envelope grew x{env / max(hist[0], 1e-12):.2g} in "
                          f"{2 * s.growth_windows * s.growth_window_s * 1e3:g} ms (x{env / max(mid, 1e-12):.2g} in the "
                          f"last {s.growth_windows * s.growth_window_s * 1e3:g}) to {env:.3g} N: the loop is unstable",
                          tick, t_s)
                return False
            hist.append(env)
        return True

    def status(self) -> dict:
        """JSON-able summary (called off the loop thread; reads only)."""
        return {
            "fault": None if self.fault is None else self.fault.to_dict(),
            "faults_total": self.faults_total,
            "recent_faults": [f.to_dict() for f in list(self.history)[-5:]],
            "ignored_channels": [i + 1 for i in range(N_CHANNELS) if self.ignored[i]],
            "floor_failed": self.floor_failed,
            "twist_rms_m_per_s2": math.sqrt(max(self._twist2, 0.0)),
            # rigid-body part of the readings, rms per sensor over twist_time_constant_s
            "accel_rms_m_per_s2": math.sqrt(max(self._rigid2, 0.0) / N_CHANNELS),
        }
