"""Test doubles for the runtime's unit tests (no tests here; imported by tests/test_runtime_*.py).

``NoiseDriver`` is a Driver whose frames are seeded noise plus an optional scripted override per
tick; it records every command written. ``GainController`` is a StepControllerLike with
v = -G y (stable for small G, or an unstable positive-feedback integrator), and ``FakeDesigns``
hands them out by design name. They let the loop, supervisor and protocol be tested without
the plant or the controller design packages.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from avis.config import load_payload
from avis.drivers.base import ActuatorCommand, Driver, DriverTimeoutError, SensorFrame
from avis.runtime.bundle import ControllerBundle, prepare_bundle
from avis.runtime.settings import RuntimeSettings


class NoiseDriver(Driver):
    """Frames of seeded Gaussian noise [m/s^2]; ``hook(tick, frame)`` may alter each frame."""

    name = "noise"

    def __init__(self, rms: float = 1e-3, seed: int = 0, hook: Callable[[int, SensorFrame], None] | None = None,
                 base: bool = True) -> None:
        super().__init__()
        self.rng = np.random.default_rng(seed)
        self.rms = rms
        self.hook = hook
        self.frame = SensorFrame(base_accel_m_per_s2=np.zeros(4) if base else None)
        self.k = 0
        self.writes: list[tuple[int, np.ndarray, bool]] = []
        self.timeouts: set[int] = set()

    @property
    def has_base_sensors(self) -> bool:
        return self.frame.base_accel_m_per_s2 is not None

    def _read(self) -> SensorFrame:
        k = self.k
        self.k += 1
        if k in self.timeouts:
            raise DriverTimeoutError(f"noise: no frame at tick {k}")
        f = self.frame
        f.t_s = k * 5e-4
        f.seq = k
        f.accel_m_per_s2[:] = self.rms * self.rng.standard_normal(4)
        if f.base_accel_m_per_s2 is not None:
            f.base_accel_m_per_s2[:] = self.rms * self.rng.standard_normal(4)
        f.valid[:] = True
        if self.hook is not None:
            self.hook(k, f)
        return f

    def _write(self, command: ActuatorCommand) -> None:
        self.writes.append((command.seq, command.force_N.copy(), command.enable))

    def forces(self) -> np.ndarray:
        return np.array([w[1] for w in self.writes])


class GainController:
    """v = -gain * y + integrator * sum(y): a StepControllerLike double."""

    def __init__(self, name: str, gain: float = 10.0, integrate: float = 0.0, offset: float = 0.0,
                 sensor_mask: np.ndarray | None = None) -> None:
        self.name = name
        self.rate_hz = 2000.0
        self.sensor_mask = np.ones(4, dtype=bool) if sensor_mask is None else sensor_mask
        self.gain, self.integrate, self.offset = gain, integrate, offset
        self._acc = np.zeros(4)
        self._out = np.zeros(4)
        self._bias = np.zeros(4)
        self.initialized_with: np.ndarray | None = None
        self.applied_log: list[np.ndarray] = []

    def step(self, accel: np.ndarray) -> np.ndarray:
        self._acc += accel
        self._out[:] = self._bias - self.gain * accel * self.sensor_mask + self.integrate * self._acc + self.offset
        return self._out

    def reset(self) -> None:
        self._acc[:] = 0.0
        self._bias[:] = 0.0

    def initialize(self, force_N: np.ndarray, accel_m_per_s2: np.ndarray | None = None,
                   offset_m_per_s2: np.ndarray | None = None) -> None:
        self.initialized_with = np.array(force_N, dtype=float)
        self._bias[:] = force_N

    def applied(self, force_N: np.ndarray) -> None:
        if len(self.applied_log) < 10:
            self.applied_log.append(force_N.copy())

    def activate(self, force_N: np.ndarray, accel_m_per_s2: np.ndarray | None = None,
                 offset_m_per_s2: np.ndarray | None = None) -> None:
        self.reset()
        self.initialize(force_N, accel_m_per_s2, offset_m_per_s2)

    def deactivate(self) -> None:
        pass


class FakeDesigns:
    def __init__(self, factory: Callable[[str], GainController], fail: tuple[str, ...] = ()) -> None:
        self.factory, self.fail = factory, fail
        self.report = {"fake": True}
        self.ok = not fail

    def make(self, name: str) -> GainController:
        if name in self.fail:
            raise ValueError(f"{name} failed its checks (fake)")
        return self.factory(name)


def fake_designer(factory: Callable[[str], GainController] = lambda n: GainController(n), fail: tuple[str, ...] = ()):
    def designer(cfg, rate_hz, mask):
        def make(name: str) -> GainController:
            c = factory(name)
            if mask is not None:
                c.sensor_mask = np.asarray(mask, dtype=bool)
            return c
        return FakeDesigns(make, fail)
    return designer


def fake_bundle(path=None, factory=lambda n: GainController(n), fail=(), rate_hz: float = 2000.0,
                cfg=None) -> ControllerBundle:
    cfg = cfg if cfg is not None else load_payload(path)
    return prepare_bundle(cfg, rate_hz, fake_designer(factory, fail))


def settings(**kw) -> RuntimeSettings:
    return RuntimeSettings(**kw)
