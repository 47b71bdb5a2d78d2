"""What the CAN and serial hardware emulators share: the plant behind them, the amplifiers'
enable/watchdog logic, the lockstep sampling with its fault injection, the command line and
the process loop. The fault schedule is in :mod:`.faults`, the pseudo-terminal in :mod:`.pty`.

The emulators play the sensor and amplifier nodes for hardware-in-the-loop tests. They are
paced by the controller (lockstep): every command set received steps the plant by one loop
period and is answered with the next sensor sample, so a HIL run is deterministic and needs no
real time.

The plant is :class:`avis.drivers.sim.SimulatedPlant`, the sim driver's own, configured from
the payload's ``simulation:`` section, so the emulated hardware and ``--driver sim`` show the
same table for the same payload and seed.
"""
from __future__ import annotations

import argparse
import enum
import signal
import time
from dataclasses import dataclass, replace
from typing import Any, Callable, Sequence

import numpy as np

from avis.plant.geometry import N_CHANNELS

from avis.drivers.emulators.faults import Fault, FaultPlan, write_events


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
        self._late: list[Any] = []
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
        late, self._late = self._late, []
        if plan.active("delay", n):
            self._held, frames = frames, []
        elif plan.active("late", n):
            self._late, frames = frames, []
        self.outbox.extend(late)  # a stalled sample comes first, in order
        self.outbox.extend(frames)
        self.outbox.extend(held)


# --- process ---------------------------------------------------------------------------------
def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Options both emulators take: payload, rate, seed, floor excitation, faults, watchdog."""
    parser.add_argument("--link", required=True, help="path where the pseudo-terminal appears")
    parser.add_argument("--config", default=None, help="payload YAML (default: the embedded default)")
    parser.add_argument("--rate", type=float, default=None, help="loop rate [Hz] (default: the payload's runtime.rate_hz)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--floor-rms", type=float, default=None,
                        help="floor acceleration [m/s^2 rms] (default: the payload's simulation.floor)")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND:AT[:N|SECONDS]",
                        help="schedule a fault (drop, corrupt, stale, duplicate, delay, late, garbage, bus_error, "
                             "silent, unplug); repeatable")
    parser.add_argument("--watchdog-wall", type=float, default=0.25, help="amplifier heartbeat timeout, wall clock [s]")
    parser.add_argument("--events", default=None, help="append a JSON line per injected fault to this file")


@dataclass(frozen=True)
class EmulatorSetup:
    """What :func:`build_common` makes from the common options.

    Attributes
    ----------
    cfg : PayloadConfig
    rate_hz : float
        Loop rate [Hz]: plant time advances 1 / rate_hz per sample.
    plant : SimulatedPlant
    faults : FaultPlan
    amplifiers : Amplifiers
    sensor_range_m_per_s2 : float
        Accelerometer full scale (the payload's ``sensors.range_m_per_s2``).
    seed : int
    """

    cfg: Any
    rate_hz: float
    plant: Any
    faults: FaultPlan
    amplifiers: "Amplifiers"
    sensor_range_m_per_s2: float
    seed: int


def build_common(args: argparse.Namespace) -> EmulatorSetup:
    """The plant, faults and amplifiers the common options describe."""
    from avis.config import load_payload

    cfg = load_payload(args.config)
    rate = float(args.rate if args.rate is not None else cfg.section("runtime")["rate_hz"])
    return EmulatorSetup(cfg=cfg, rate_hz=rate, plant=make_plant(cfg, rate, args.floor_rms, args.seed),
                         faults=FaultPlan(tuple(Fault.parse(t) for t in args.fault)),
                         amplifiers=Amplifiers(watchdog_wall_s=args.watchdog_wall),
                         sensor_range_m_per_s2=float(cfg.section("sensors")["range_m_per_s2"]), seed=args.seed)


def emulator_main(argv: Sequence[str] | None, prog: str, doc: str,
                  add_arguments: Callable[[argparse.ArgumentParser], None],
                  serve: Callable[[argparse.Namespace], int]) -> int:
    """``python -m avis.drivers.emulators.<bus>``: parse the arguments, serve until signalled."""
    parser = argparse.ArgumentParser(prog=prog, description=doc.splitlines()[0])
    add_arguments(parser)
    return serve(parser.parse_args(argv))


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
