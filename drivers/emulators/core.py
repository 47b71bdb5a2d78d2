"""What the CAN and serial hardware emulators share: the plant behind them, the amplifiers'
enable/watchdog logic, the fault schedule, and the board's end of a pseudo-terminal.

The emulators play the sensor and amplifier nodes for hardware-in-the-loop tests. They are
paced by the controller (lockstep): every command set received steps the plant by one loop
period and is answered with the next sensor sample, so a HIL run is deterministic and needs no
real time. Faults are scheduled by sample number, so a test knows exactly which sample broke.

The plant is :class:`avis.drivers.sim.SimulatedPlant`, the sim driver's own, configured from
the payload's ``simulation:`` section, so the emulated hardware and ``--driver sim`` show the
same table for the same payload and seed.
"""
from __future__ import annotations

import enum
import errno
import json
import os
import select
import signal
import time
import tty
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from avis.plant.geometry import N_CHANNELS



# --- plant ---------------------------------------------------------------------------------
def make_plant(cfg: Any, rate_hz: float, floor_rms_m_per_s2: float | None = None, seed: int = 0) -> Any:
    """The simulated plant behind an emulator: the sim driver's own :class:`SimulatedPlant`.

    Its physics, floor and noise come from the payload's ``simulation:`` section exactly as for
    ``avis run --driver sim``, so a HIL run and a sim run of one payload and seed see the same
    table; ``floor_rms_m_per_s2`` overrides only the floor level.
    """
    from avis.drivers.sim import SimSettings, SimulatedPlant

    settings = SimSettings.from_config(cfg)
    if floor_rms_m_per_s2 is not None:
        settings = settings.with_(floor=replace(settings.floor, level_m_per_s2_rms=float(floor_rms_m_per_s2)))
    return SimulatedPlant(cfg, rate_hz, settings, seed)


# --- amplifiers ----------------------------------------------------------------------------
class AmpState(enum.IntEnum):
    """AMP_STATUS.State (config/avis.dbc) / serial STATUS amp_state."""

    DISABLED = 0
    ENABLED = 1
    WATCHDOG = 2
    FAULT = 3


class Amplifiers:
    """The four amplifiers' enable logic and watchdog, as their firmware would run it.

    Output is the last good command only while (a) a heartbeat with enable arrived within
    ``watchdog_s`` of plant time and ``watchdog_wall_s`` of wall time, and (b) the command
    itself was accepted (checksum and advancing counter) this tick. Otherwise the output is
    zero; a watchdog trip latches until the next heartbeat with enable.

    Parameters
    ----------
    watchdog_s : float
        Heartbeat timeout in plant (lockstep) time [s].
    watchdog_wall_s : float
        Heartbeat timeout in wall-clock time [s]: the controller stopped talking altogether.
    clock : callable
        Wall clock [s] (injectable for tests).
    """

    def __init__(self, watchdog_s: float = 0.05, watchdog_wall_s: float = 0.25,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.watchdog_s, self.watchdog_wall_s, self._clock = watchdog_s, watchdog_wall_s, clock
        self.state = AmpState.DISABLED
        self.force_N = np.zeros(N_CHANNELS)
        self.command_errors = 0
        self._hb_t = -np.inf
        self._hb_wall = -np.inf
        self._hb_counter: int | None = None
        self._cmd_counter: int | None = None

    def heartbeat(self, counter: int, enable: bool, t_s: float, modulo: int = 16) -> None:
        """A heartbeat arrived (already checksum-checked) at plant time ``t_s``."""
        if self._hb_counter is not None and counter == self._hb_counter:
            self.command_errors = min(self.command_errors + 1, 3)
            return  # a repeated heartbeat is no proof of life
        self._hb_counter = counter
        self._hb_t, self._hb_wall = t_s, self._clock()
        self.state = AmpState.ENABLED if enable else AmpState.DISABLED
        if not enable:
            self.force_N[:] = 0.0

    def command(self, force_N: np.ndarray | None, counter: int | None, enable: bool, modulo: int = 16) -> None:
        """This tick's command; ``force_N`` None means it was rejected (checksum, missing)."""
        if force_N is None or counter is None or counter == self._cmd_counter or not np.all(np.isfinite(force_N)):
            self.command_errors = min(self.command_errors + 1, 3)
            self.force_N[:] = 0.0
            return
        self._cmd_counter = counter
        if self.state is AmpState.ENABLED and enable:
            self.force_N[:] = force_N
        else:
            self.force_N[:] = 0.0

    def check(self, t_s: float) -> AmpState:
        """Apply the watchdogs at plant time ``t_s`` (and now, on the wall clock)."""
        if self.state is AmpState.ENABLED and (t_s - self._hb_t > self.watchdog_s
                                               or self._clock() - self._hb_wall > self.watchdog_wall_s):
            self.state = AmpState.WATCHDOG
        if self.state is not AmpState.ENABLED:
            self.force_N[:] = 0.0
        return self.state

    def output(self, t_s: float) -> np.ndarray:
        """Forces the amplifiers deliver for the next period [N]."""
        self.check(t_s)
        return self.force_N


# --- faults --------------------------------------------------------------------------------
FAULT_KINDS = ("drop", "corrupt", "stale", "duplicate", "delay", "garbage", "bus_error", "silent", "unplug")


@dataclass(frozen=True)
class Fault:
    """One scheduled fault.

    Attributes
    ----------
    kind : str
        drop (first frame of a sample not sent), corrupt (one bit flipped after the checksum),
        stale (counter / sequence not advanced), duplicate (sample sent twice), delay (sample
        held back and sent after the next one), garbage (random bytes on the line / a frame of
        random bytes), bus_error (CAN error frame), silent (no answers for ``seconds``),
        unplug (port closed for ``seconds``, then a new one at the same path).
    at_sample : int
        First sample affected (0-based, counting samples the emulator produced).
    count : int
        Number of consecutive samples affected (per-sample kinds).
    seconds : float
        Duration of silent / unplug [s] of wall time (no samples are produced meanwhile).
    """

    kind: str
    at_sample: int
    count: int = 1
    seconds: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r}; known: {', '.join(FAULT_KINDS)}")
        if self.at_sample < 0 or self.count < 1 or self.seconds < 0:
            raise ValueError(f"fault {self.kind}: at_sample >= 0, count >= 1, seconds >= 0 required")

    def hits(self, sample: int) -> bool:
        return self.at_sample <= sample < self.at_sample + self.count

    @classmethod
    def parse(cls, text: str) -> "Fault":
        """``kind:at_sample[:count]`` or, for silent/unplug, ``kind:at_sample:seconds``."""
        parts = text.split(":")
        if len(parts) not in (2, 3):
            raise ValueError(f"fault {text!r}: expected kind:at_sample[:count|seconds]")
        kind = parts[0].strip()
        try:
            at = int(parts[1])
            if kind in ("silent", "unplug"):
                return cls(kind, at, 1, float(parts[2]) if len(parts) == 3 else 0.5)
            return cls(kind, at, int(parts[2]) if len(parts) == 3 else 1)
        except ValueError as exc:
            raise ValueError(f"fault {text!r}: {exc}") from None


@dataclass
class FaultPlan:
    """The faults of one emulator run, and a log of when each was injected."""

    faults: tuple[Fault, ...] = ()
    log: list[dict[str, Any]] = field(default_factory=list)
    _reported: set[tuple[int, int]] = field(default_factory=set)

    def active(self, kind: str, sample: int) -> Fault | None:
        for i, f in enumerate(self.faults):
            if f.kind == kind and f.hits(sample):
                if (i, sample) not in self._reported:
                    self._reported.add((i, sample))
                    self.log.append({"kind": kind, "sample": sample, "wall_s": time.time()})
                return f
        return None


# --- pseudo-terminal -----------------------------------------------------------------------
class PtyPort:
    """The hardware's end of a pseudo-terminal, published at a stable path (a symlink).

    The controller opens ``link_path`` as it would open /dev/serial/by-id/...; ``unplug()``
    closes the terminal (the controller's reads fail with EIO) and removes the link, and
    ``plug()`` creates a new terminal behind the same path, as udev does when a USB adapter
    comes back. The emulator keeps its own handle on the slave side so the master does not see
    EIO while the controller has the port closed.
    """

    def __init__(self, link_path: str | Path) -> None:
        self.link_path = Path(link_path)
        self._master: int | None = None
        self._slave: int | None = None
        self.plug()

    @property
    def plugged(self) -> bool:
        return self._master is not None

    @property
    def device(self) -> str:
        assert self._slave is not None
        return os.ttyname(self._slave)

    def plug(self) -> None:
        if self._master is not None:
            return
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR/LF translation: the line carries binary / slcan text
        tty.setraw(master)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = self.link_path.with_name(self.link_path.name + ".new")
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.link_path)

    def unplug(self) -> None:
        try:
            self.link_path.unlink()
        except FileNotFoundError:
            pass
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None

    def read(self, timeout_s: float) -> bytes:
        """Bytes from the controller, waiting up to ``timeout_s``; b'' when none."""
        if self._master is None:
            time.sleep(timeout_s)
            return b""
        ready, _, _ = select.select([self._master], [], [], timeout_s)
        if not ready:
            return b""
        try:
            return os.read(self._master, 65536)
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EAGAIN):
                return b""
            raise

    def write(self, data: bytes) -> None:
        """Send bytes to the controller (dropped when unplugged)."""
        view = memoryview(data)
        while view and self._master is not None:
            try:
                n = os.write(self._master, view)
            except BlockingIOError:
                select.select([], [self._master], [], 0.05)
                continue
            except OSError as exc:
                if exc.errno == errno.EIO:
                    return
                raise
            view = view[n:]

    def close(self) -> None:
        self.unplug()


# --- the lockstep node -----------------------------------------------------------------------
class LockstepNode:
    """Sensor sampling and fault injection shared by the CAN and serial emulators.

    Each call of :meth:`_produce` is one sample: the plant steps one period with the
    amplifiers' output (sample 0 is the plant at rest, as the sim driver's first read), the
    sample is encoded by the subclass (:meth:`_encode_sample`, a list of frames), and the
    scheduled faults act on that list before it joins ``outbox``. Subclasses provide
    ``_encode_sample(counter, accel, base)``, ``_counter(n)``, ``_corrupt(frame)``,
    ``_garbage()`` and optionally ``_bus_error()``.
    """

    def __init__(self, plant: Any, rate_hz: float, amplifiers: Amplifiers | None, faults: FaultPlan | None,
                 sensor_range_m_per_s2: float, seed: int, clock: Callable[[], float]) -> None:
        self.plant, self.rate_hz = plant, float(rate_hz)
        self.amps = amplifiers or Amplifiers(clock=clock)
        self.faults = faults or FaultPlan()
        self.range = float(sensor_range_m_per_s2)
        self._clock = clock
        self._rng = np.random.default_rng(seed)
        self.sample = 0
        self.t_s = 0.0
        self.outbox: list[Any] = []
        self.silent_until = -np.inf
        self.unplug_request: Fault | None = None
        self._held: list[Any] = []
        self._amp_state = self.amps.state
        self.last_accel = np.zeros(N_CHANNELS)
        self.last_base = np.zeros(N_CHANNELS)

    # subclass hooks -----------------------------------------------------------------------------
    def _encode_sample(self, counter: int, accel: np.ndarray, base: np.ndarray) -> list[Any]:  # pragma: no cover
        raise NotImplementedError

    def _counter(self, n: int) -> int:  # pragma: no cover
        raise NotImplementedError

    def _corrupt(self, frame: Any) -> Any:  # pragma: no cover
        raise NotImplementedError

    def _garbage(self) -> Any:  # pragma: no cover
        raise NotImplementedError

    def _bus_error(self) -> Any:
        return None  # a serial line has no error frames

    def _copy(self, frame: Any) -> Any:
        return frame

    def watch(self) -> None:
        """Run the amplifiers' watchdog between frames and log every change of their state.

        Called by the transport loop even when nothing arrives, so a controller that stops
        talking (crashed, cable pulled) is seen: the outputs drop to zero on their own.
        """
        before = self.amps.force_N.copy()
        state = self.amps.check(self.t_s)
        if state is not self._amp_state:
            self._amp_state = state
            self.faults.log.append({"kind": "amp_state", "state": state.name, "sample": self.sample,
                                    "force_before_N": before.tolist(), "wall_s": time.time()})

    # sampling --------------------------------------------------------------------------------
    def over_range(self, values: np.ndarray) -> list[bool]:
        return [not abs(float(v)) <= self.range for v in values]

    def _produce(self) -> None:
        """One sample: step the plant, encode, inject the faults scheduled for it."""
        n = self.sample
        if n == 0:
            accel, base = self.plant.accel_m_per_s2.copy(), self.plant.base_accel_m_per_s2.copy()
        else:
            accel, base = self.plant.step(self.amps.output(self.t_s))
            self.t_s += 1.0 / self.rate_hz
        self.sample += 1
        self.last_accel[:], self.last_base[:] = accel, base
        plan = self.faults
        now = self._clock()
        if now < self.silent_until:
            return
        f = plan.active("silent", n)
        if f is not None:
            self.silent_until = now + f.seconds
            return
        f = plan.active("unplug", n)
        if f is not None:
            self.unplug_request = f
            return
        # stale: the counter / sequence does not advance although the data is new.
        counter = self._counter(n - 1 if plan.active("stale", n) and n > 0 else n)
        frames = self._encode_sample(counter, accel, base)
        if plan.active("corrupt", n):
            frames[0] = self._corrupt(frames[0])
        if plan.active("drop", n):
            frames = frames[1:]
        if plan.active("duplicate", n):
            frames = frames + [self._copy(m) for m in frames]
        if plan.active("garbage", n):
            frames.insert(0, self._garbage())
        if plan.active("bus_error", n):
            err = self._bus_error()
            if err is not None:
                frames.insert(0, err)
        held, self._held = self._held, []
        if plan.active("delay", n):
            self._held, frames = frames, []
        self.outbox.extend(frames)
        self.outbox.extend(held)


def write_events(path: str | None, faults: FaultPlan, done: int) -> int:
    """Append the fault-log entries after the first ``done`` to ``path`` (JSON lines)."""
    if path and len(faults.log) > done:
        with open(path, "a", encoding="utf-8") as fh:
            for ev in faults.log[done:]:
                fh.write(json.dumps(ev) + "\n")
    return len(faults.log)


def run_until_signalled(transport: Any, node: LockstepNode, events_path: str | None, banner: str,
                        close: Callable[[], None]) -> int:
    """Service ``transport`` until SIGTERM / SIGINT, logging injected faults and amplifier
    state changes; then ``close()``."""
    faults = node.faults
    stop = {"now": False}

    def on_signal(*_: object) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print(banner, flush=True)
    logged = 0
    try:
        while not stop["now"]:
            transport.service(0.02)
            node.watch()
            logged = write_events(events_path, faults, logged)
    finally:
        write_events(events_path, faults, logged)
        close()
    return 0
