"""Real-time step objects: a designed discrete controller, run one sample at a time.

Every controller of this package, whatever its structure (second-order sections, observer plus
state feedback, Kalman filter plus LQR), is realized for the loop as one fused discrete state
space

    s[k+1] = A s[k] + B y[k] + B_w (a[k] - v[k])
    v[k]   = C s[k] + D y[k]

with y the four collocated accelerations [m/s^2], v the four commanded forces [N] and a the
force that was really applied after saturation and slew limits. The B_w term is the
anti-windup path: it keeps the controller's internal state consistent with what the actuators
did (for observer-based designs B_w writes the applied force into the observer's copy of the
one-sample delay, which is exact; for loop shaping it is a back-calculation gain).

The hot path is one matrix-vector product: [s[k+1]; v[k]] = [[A, B], [C, D]] [s[k]; y[k]],
computed with ``np.dot(..., out=...)`` into two buffers allocated once in the constructor and
used in turn.
"""
from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

from avis import kernels
from avis.plant.geometry import N_CHANNELS


class StepControllerLike(Protocol):
    """A controller as the loop runs it: a lifecycle around a per-tick step.

    In the spirit of ros2_control's controller interface (configure / activate / update /
    deactivate) and simple-pid's bumpless start: the loop calls :meth:`activate` when the
    controller takes over (from the force the actuators hold, the latest reading and the sensor
    offsets), then once per tick :meth:`step` and :meth:`applied` (the force really applied after
    the limits, so the controller does not wind up), and :meth:`deactivate` when it hands over.
    :class:`StepController` and :class:`PassiveController` implement it.
    """

    name: str
    rate_hz: float
    sensor_mask: np.ndarray

    def activate(self, force_N: np.ndarray, accel_m_per_s2: np.ndarray | None = None,
                 offset_m_per_s2: np.ndarray | None = None) -> None:
        """Take over bumplessly: the next outputs continue the force the actuators hold.

        Parameters
        ----------
        force_N : (4,) array [N]
            The force the actuators hold now.
        accel_m_per_s2 : (4,) array [m/s^2], optional
            The latest reading (zero if omitted).
        offset_m_per_s2 : (4,) array [m/s^2], optional
            The readings' constant part (the accelerometers' offsets); None: no offset.
        """
        ...

    def step(self, accel_m_per_s2: np.ndarray) -> np.ndarray:
        """One tick: accelerations in, commanded forces out.

        Parameters
        ----------
        accel_m_per_s2 : (4,) array [m/s^2]
            The four collocated accelerations of this tick.

        Returns
        -------
        (4,) array [N]
            The commanded forces (may be a preallocated array the next call overwrites).
        """
        ...

    def applied(self, force_N: np.ndarray) -> None:
        """Anti-windup: the force really applied for the last commanded one.

        Parameters
        ----------
        force_N : (4,) array [N]
            The force after saturation and slew limits.
        """
        ...

    def deactivate(self) -> None:
        """The loop no longer steps it (another controller, or none, took over)."""
        ...


def _mask(sensor_mask: np.ndarray | None) -> np.ndarray:
    m = np.ones(N_CHANNELS, dtype=bool) if sensor_mask is None else np.asarray(sensor_mask, dtype=bool).copy()
    if m.shape != (N_CHANNELS,):
        raise ValueError(f"sensor_mask must have shape (4,), got {m.shape}")
    m.setflags(write=False)
    return m


class StepController:
    """A discrete controller in fused state-space form, stepped once per loop tick.

    Parameters
    ----------
    name : str
        Design name (``loop_shaping``, ``pole_placement``, ``lqg``).
    rate_hz : float
        Loop rate the controller was discretized for [Hz].
    A, B, C, D : ndarray
        Controller realization, shapes (n, n), (n, 4), (4, n), (4, 4); inputs accelerations
        [m/s^2], outputs forces [N].
    B_w : ndarray, shape (n, 4), optional
        Anti-windup gain from (applied - commanded) force [N] into the state; zero if omitted.
    sensor_mask : (4,) array of bool [-], optional
        Channels the design uses (False: a lost accelerometer); the columns of B and D for
        lost channels must be zero. Default: all four.
    force_limit_N : float, optional
        If given, ``step`` clips its output to +-force_limit_N and runs the anti-windup path
        itself (as if :meth:`applied` had been called with the clipped force).
    held_force_states : slice, optional
        States that hold a copy of the force the actuators apply now (the observer designs'
        one-sample delay register); :meth:`initialize` sets them to the given force exactly.

    Notes
    -----
    ``step`` returns the same preallocated output array every call; copy it to keep a value.
    """

    def __init__(self, name: str, rate_hz: float, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                 B_w: np.ndarray | None = None, sensor_mask: np.ndarray | None = None,
                 force_limit_N: float | None = None, held_force_states: slice | None = None) -> None:
        A, B, C, D = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (A, B, C, D))
        n = A.shape[0]
        if A.shape != (n, n) or B.shape != (n, N_CHANNELS) or C.shape != (N_CHANNELS, n) or D.shape != (N_CHANNELS, N_CHANNELS):
            raise ValueError(f"controller matrices have inconsistent shapes A{A.shape} B{B.shape} C{C.shape} D{D.shape}")
        B_w = np.zeros((n, N_CHANNELS)) if B_w is None else np.asarray(B_w, dtype=float)
        if B_w.shape != (n, N_CHANNELS):
            raise ValueError(f"B_w must have shape ({n}, 4), got {B_w.shape}")
        for label, M in (("A", A), ("B", B), ("C", C), ("D", D), ("B_w", B_w)):
            if not np.all(np.isfinite(M)):
                raise ValueError(f"controller matrix {label} has non-finite entries")
        if force_limit_N is not None and not force_limit_N > 0:
            raise ValueError(f"force_limit_N must be > 0, got {force_limit_N}")
        self.name = name
        self.rate_hz = float(rate_hz)
        self.sensor_mask = _mask(sensor_mask)
        lost = ~self.sensor_mask
        if np.any(B[:, lost]) or np.any(D[:, lost]):
            raise ValueError("controller reads a channel that sensor_mask marks as lost")
        self.force_limit_N = force_limit_N
        self.held_force_states = held_force_states
        self.n_states = n
        self.A, self.B, self.C, self.D, self.B_w = A, B, C, D, B_w
        self._M = np.ascontiguousarray(np.block([[A, B], [C, D]]))
        self._M_dot = self._M.dot  # the bound method skips np.dot's dispatch (~0.1 us a call)
        self._B_w = np.ascontiguousarray(B_w)
        # Two buffers used in turn ("ping-pong"): step() reads [s[k]; y[k]] from one and writes
        # [s[k+1]; v[k]] into the other, whose v part is then overwritten by the next y. That
        # saves the copy s[k] <- s[k+1] (one numpy call, ~0.5 us on a tick of ~15 us).
        self._bufs = (np.zeros(n + N_CHANNELS), np.zeros(n + N_CHANNELS))
        # Observer designs: B_w only writes the applied force into the delay register, so
        # applied() is a copy there instead of a matrix product (one register view per buffer).
        register = False
        if held_force_states is not None:
            reg = np.zeros_like(B_w)
            reg[held_force_states] = np.eye(N_CHANNELS)
            register = bool(np.array_equal(reg, B_w))
        # Per buffer: (buffer, state, input/output, delay register or None).
        self._views = tuple((b, b[:n], b[n:], b[:n][held_force_states] if register else None) for b in self._bufs)
        self._k = 0
        self._z, self._s, self._y, self._register = self._views[0]  # the buffer that holds s[k]
        self._out = np.zeros(N_CHANNELS)         # what step() returns
        self._dw = np.zeros(N_CHANNELS)          # applied - commanded
        self._clipped = np.zeros(N_CHANNELS)
        self._corr = np.zeros(n)
        # The compiled step (avis.kernels): copy in, product, copy out in one call.
        self._kern: object | None = None
        self._kern_step: Callable[..., None] | None = None
        if kernels.compiled is not None:
            self._kern = kernels.compiled.ss_new(self._M, *self._bufs, self._out)
            self._kern_step = kernels.compiled.ss_step

    # -- hot path ------------------------------------------------------------------------------
    def step(self, accel_m_per_s2: np.ndarray) -> np.ndarray:
        """One tick: accelerations y[k] [m/s^2] in, commanded forces v[k] [N] out.

        [s[k+1]; v[k]] = [[A, B], [C, D]] [s[k]; y[k]] (the fused realization of the module
        docstring); with ``force_limit_N`` set, v[k] is clipped and :meth:`applied` is run
        with the clipped force.

        Parameters
        ----------
        accel_m_per_s2 : (4,) array [m/s^2]
            The four collocated accelerations y[k] of this tick (lost channels are not read).

        Returns
        -------
        (4,) array [N]
            The commanded forces v[k] (clipped to +-force_limit_N when that is set): the
            controller's preallocated output array, overwritten by the next call (copy it to
            keep a value).
        """
        k = 1 - self._k
        view = self._views[k]  # [s[k+1]; v[k]] goes into the other buffer
        if self._kern_step is not None:
            try:
                self._kern_step(self._kern, self._k, accel_m_per_s2)
            except (TypeError, ValueError):  # not four float64 values: convert as numpy would
                self._kern_step(self._kern, self._k, kernels.as_float4(accel_m_per_s2))
        else:
            self._y[:] = accel_m_per_s2
            self._M_dot(self._z, out=view[0])
            self._out[:] = view[2]
        self._k = k
        self._z, self._s, self._y, self._register = view
        out = self._out
        if self.force_limit_N is not None:
            np.clip(out, -self.force_limit_N, self.force_limit_N, out=self._clipped)
            self.applied(self._clipped)
        return out

    def applied(self, force_N: np.ndarray) -> None:
        """Anti-windup: the force really applied for the last commanded one.

        Call after :meth:`step` when saturation or slew limits changed the command; the
        state is corrected by B_w (applied - commanded) so the controller does not wind up
        (for the observer designs that is writing the applied force into the one-sample delay
        register, which is exact). The output array then holds the applied force.

        Parameters
        ----------
        force_N : (4,) array [N]
            The force the actuators really apply for the last command of :meth:`step`
            (after saturation and slew limits).
        """
        if self._register is not None:
            self._register[:] = force_N
            self._out[:] = force_N
        elif force_N.tolist() != self._out.tolist():
            # (When nothing was limited, applied == commanded and B_w (a - v) is zero: the
            # comparison on plain floats costs less than the four numpy calls it saves.)
            np.subtract(force_N, self._out, out=self._dw)
            np.dot(self._B_w, self._dw, out=self._corr)
            self._s += self._corr
            self._out[:] = force_N

    # -- off the hot path ----------------------------------------------------------------------
    def activate(self, force_N: np.ndarray, accel_m_per_s2: np.ndarray | None = None,
                 offset_m_per_s2: np.ndarray | None = None) -> None:
        """Bumpless take-over: :meth:`reset`, then :meth:`initialize`.

        Called by the loop when this controller takes over (from another controller, from
        passive, or after a payload swap): the next outputs continue the force the actuators
        hold instead of jumping.

        Parameters
        ----------
        force_N : (4,) array [N]
            The force the actuators hold now; the first output is this force.
        accel_m_per_s2 : (4,) array [m/s^2], optional
            The latest reading y (zero if omitted).
        offset_m_per_s2 : (4,) array [m/s^2], optional
            The readings' constant part (the accelerometers' offsets); the controller starts
            in the steady state of that input (see :meth:`initialize`). None: no offset.
        """
        self.reset()
        self.initialize(force_N, accel_m_per_s2, offset_m_per_s2)

    def deactivate(self) -> None:
        """Nothing to release: the state stays as it was (the next :meth:`activate` resets it)."""

    def reset(self) -> None:
        """Zero the internal state and the last output."""
        for b in self._bufs:
            b[:] = 0.0
        self._out[:] = 0.0

    #: Ticks over which :meth:`initialize` makes the output stay at the given force (x n_states).
    HORIZON_PER_STATE = 2

    def initialize(self, force_N: np.ndarray, accel_m_per_s2: np.ndarray | None = None,
                   offset_m_per_s2: np.ndarray | None = None) -> None:
        """Bumpless start: the state from which the controller keeps giving ``force_N``.

        With y the current acceleration (zero if not given), the first output is C s + D y and,
        without further input, the output j ticks on is C A^j s. The state solves, in the
        least-squares sense, C s = force - D y and C A^j s = force for j = 1 .. N-1 (N = 2 n_states
        ticks; j = 0 weighted 1e4 times, so the first output is the force to ~1e-8 of it):
        least squares on the observable part (the rows are the controller's observability
        matrix [C; CA; CA^2; ...], the matrix of the seed's eq. 41), minimum norm on the rest. The controller then starts on the
        trajectory that holds this force, and what it does next is its response to the input
        that comes. A state that only meets C s = force - D y (minimum norm) excites the fast
        modes (lead, roll-off) and the outputs jump on the next ticks; one that assumes the
        input stays at y would wind the integrating states up against an acceleration that
        in fact oscillates. Used when the runtime switches from another controller or in a
        payload swap.

        ``offset_m_per_s2`` is the readings' constant part (an accelerometer offset: the plate
        on its springs has no mean acceleration, so the mean of the readings is the sensors'
        offset). The controller starts in the steady state that this input has had forever,
        s_o = (I - A)^-1 B y_o with output K(1) y_o = C s_o + D y_o (zero for a design that
        blocks DC, such as loop shaping's offset high-pass), plus the trajectory above for
        force - K(1) y_o with input y - y_o. Without it a slow high-pass and leaky integrator
        (0.02 Hz, 8 s) would see the offset as a step at the start and turn a 1-2 cm/s^2 offset
        into a skyhook force that saturates. A design with an integrator (I - A singular: no
        steady state for a constant input) ignores the offset.

        Parameters
        ----------
        force_N : (4,) array [N]
            The force to keep giving: the force the actuators hold now.
        accel_m_per_s2 : (4,) array [m/s^2], optional
            The current reading y (zero if omitted).
        offset_m_per_s2 : (4,) array [m/s^2], optional
            The readings' constant part y_o (sensor offsets); None or all zero: no offset.
            Lost channels' entries are ignored.
        """
        f = np.asarray(force_N, dtype=float).reshape(N_CHANNELS)
        y = np.zeros(N_CHANNELS) if accel_m_per_s2 is None else np.asarray(accel_m_per_s2, dtype=float).reshape(N_CHANNELS)
        n = self.n_states
        s_o, f_o, y_o = np.zeros(n), np.zeros(N_CHANNELS), np.zeros(N_CHANNELS)
        if offset_m_per_s2 is not None and n:
            s_o, f_o, y_o = self._offset_steady_state(np.asarray(offset_m_per_s2, dtype=float).reshape(N_CHANNELS))
        s = np.zeros(n)
        free = np.ones(n, dtype=bool)
        if self.held_force_states is not None:
            # The delay register is known exactly: it holds what the actuators apply now.
            s[self.held_force_states] = f - s_o[self.held_force_states]
            free[self.held_force_states] = False
        if free.any():
            horizon = max(2, self.HORIZON_PER_STATE * n)
            rows, rhs = [], []
            CA = self.C.copy()  # C A^j
            for j in range(horizon):
                w = 1.0e4 if j == 0 else 1.0
                target = f - f_o - self.D @ (y - y_o) if j == 0 else f - f_o
                rows.append(w * CA[:, free])
                rhs.append(w * (target - CA[:, ~free] @ s[~free]))
                CA = CA @ self.A
            sol, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
            s[free] = sol
        for b in self._bufs:
            b[:] = 0.0
        self._s[:] = s + s_o
        self._out[:] = f

    def _offset_steady_state(self, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s_o, K(1) y_o, y_o) for a constant input y_o (:meth:`initialize`); zeros where the
        design has no steady state for it (an eigenvalue of A at 1) or the offset is not finite."""
        n = self.n_states
        none = np.zeros(n), np.zeros(N_CHANNELS), np.zeros(N_CHANNELS)
        if not np.all(np.isfinite(offset)) or not offset.any():
            return none
        # Lost channels read nothing the design uses (their columns of B and D are zero).
        offset = np.where(self.sensor_mask, offset, 0.0)
        I_A = np.eye(n) - self.A
        if np.min(np.abs(np.linalg.eigvals(self.A) - 1.0)) < 1e-9:
            return none
        s_o = np.linalg.solve(I_A, self.B @ offset)
        if not np.all(np.isfinite(s_o)):
            return none
        return s_o, self.C @ s_o + self.D @ offset, offset

    @property
    def state(self) -> np.ndarray:
        """Copy of the internal state s[k]."""
        return self._s.copy()

    def load_state(self, state: np.ndarray) -> None:
        """Set the internal state s[k] (a state of an equivalent realization: the caller checks).

        Parameters
        ----------
        state : (n_states,) array [realization's state units]
            The new state s[k], in this realization's coordinates (its states mix units;
            :attr:`state` of a controller with the same realization gives one).
        """
        s = np.asarray(state, dtype=float).reshape(self.n_states)
        for b in self._bufs:
            b[:] = 0.0
        self._s[:] = s

    def __repr__(self) -> str:
        return (f"StepController({self.name!r}, rate_hz={self.rate_hz}, states={self.n_states}, "
                f"sensors={self.sensor_mask.astype(int).tolist()})")


class PassiveController:
    """Always zero force: the passive mounts alone. Same interface as :class:`StepController`.

    Parameters
    ----------
    rate_hz : float
        The loop rate it runs at [Hz] (it has no dynamics; :func:`analyze_controller` and the
        loop read it).
    sensor_mask : (4,) array of bool [-], optional
        Channels that read (False: a lost accelerometer); it reads none of them, kept for the
        interface. Default: all four.
    """

    def __init__(self, rate_hz: float = 2000.0, sensor_mask: np.ndarray | None = None) -> None:
        self.name = "passive"
        self.rate_hz = float(rate_hz)
        self.sensor_mask = _mask(sensor_mask)
        self.n_states = 0
        self._out = np.zeros(N_CHANNELS)

    def step(self, accel_m_per_s2: np.ndarray) -> np.ndarray:
        """Return zero force (the same preallocated array every call).

        Parameters
        ----------
        accel_m_per_s2 : (4,) array [m/s^2]
            The four accelerations of this tick (not read).

        Returns
        -------
        (4,) array [N]
            Zeros, the same preallocated array every call.
        """
        self._out[:] = 0.0
        return self._out

    def applied(self, force_N: np.ndarray) -> None:
        """Nothing to wind up: a passive controller has no state.

        Parameters
        ----------
        force_N : (4,) array [N]
            The force really applied for the last command (ignored).
        """

    def reset(self) -> None:
        """Zero the last output."""
        self._out[:] = 0.0

    def initialize(self, force_N: np.ndarray, accel_m_per_s2: np.ndarray | None = None,
                   offset_m_per_s2: np.ndarray | None = None) -> None:
        """A passive controller cannot hold a force; the next output is zero.

        Parameters
        ----------
        force_N : (4,) array [N]
            The force the actuators hold now (not kept: the next output is zero).
        accel_m_per_s2 : (4,) array [m/s^2], optional
            The current reading (ignored).
        offset_m_per_s2 : (4,) array [m/s^2], optional
            The sensor offsets (ignored).
        """
        self._out[:] = 0.0

    def activate(self, force_N: np.ndarray, accel_m_per_s2: np.ndarray | None = None,
                 offset_m_per_s2: np.ndarray | None = None) -> None:
        """Take over: the next output is zero (a passive controller holds no force).

        Parameters
        ----------
        force_N : (4,) array [N]
            The force the actuators hold now (not kept: a passive take-over is not bumpless).
        accel_m_per_s2 : (4,) array [m/s^2], optional
            The latest reading (ignored).
        offset_m_per_s2 : (4,) array [m/s^2], optional
            The sensor offsets (ignored).
        """
        self.reset()
        self.initialize(force_N, accel_m_per_s2, offset_m_per_s2)

    def deactivate(self) -> None:
        """Nothing to release."""

    def __repr__(self) -> str:
        return f"PassiveController(rate_hz={self.rate_hz})"
