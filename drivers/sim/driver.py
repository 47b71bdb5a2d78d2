"""The simulated plant as a driver (registered name ``sim``), for the runtime and its HIL tests.

Lockstep semantics: every :meth:`read` is one sample of simulated time (t = seq / rate_hz);
the first read after activation returns sample 0, the plant at rest. :meth:`write` latches the
force that acts from the sample just read until the next one (ZOH); without a write the
previous force is held. A disabled command (``enable=False``) applies zero force.

The frame :meth:`read` returns is the driver's own, preallocated; its arrays are the plant's
reading arrays, so a tick copies nothing it does not have to.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from avis.drivers.base import (ActuatorCommand, Driver, DriverInitializationError, DriverOperationError, LinkFault,
                               SensorFrame)

from avis.drivers.sim.plant import SimulatedPlant
from avis.drivers.sim.settings import SensorFault, SimSettings


@dataclass(frozen=True)
class SimOptions:
    """The sim driver's options (``--driver-opt seed=N``).

    The simulated plant's physics is not an option: it is the payload's ``simulation:`` section,
    so one payload file describes the same table for the sim driver and the emulators.

    Attributes
    ----------
    seed : int
        Seeds floor and sensor noise.
    """

    seed: int = 0


class SimDriver(Driver):
    """Driver over :class:`~avis.drivers.sim.plant.SimulatedPlant`.

    Parameters
    ----------
    cfg : avis.config.PayloadConfig, optional
        The payload; default the embedded default payload.
    rate_hz : float, optional
        Sample rate [Hz]; default the payload's ``runtime.rate_hz``.
    settings : SimSettings, optional
        Default: the payload's ``simulation:`` section.
    seed : int
        Seeds floor and sensor noise.
    """

    name = "sim"
    options_class = SimOptions

    @classmethod
    def _from_settings(cls, cfg: Any, rate_hz: float | None, settings: SimOptions) -> "SimDriver":
        return cls(cfg=cfg, rate_hz=rate_hz, seed=settings.seed)

    def __init__(self, cfg: Any = None, rate_hz: float | None = None, settings: SimSettings | None = None,
                 seed: int = 0):
        super().__init__()
        self._cfg, self._rate_hz, self._settings_arg, self._seed = cfg, rate_hz, settings, seed
        self.plant: SimulatedPlant | None = None
        self._frame = SensorFrame()
        self._force = np.zeros(4)
        self._started = False
        self._faults: list[SensorFault] = []
        self._active_faults: list[SensorFault] = []
        self._frozen: dict[int, float] = {}
        self._stale = False

    @property
    def has_base_sensors(self) -> bool:
        return True

    @property
    def rate_hz(self) -> float:
        return self.plant.rate_hz if self.plant is not None else float(self._rate_hz or 0.0)

    # lifecycle ---------------------------------------------------------------------------
    def _configure(self) -> None:
        try:
            if self._cfg is None:
                from avis.config import load_payload

                self._cfg = load_payload()
            self.plant = SimulatedPlant(self._cfg, self._rate_hz, self._settings_arg, self._seed)
        except (ValueError, OSError) as exc:
            raise DriverInitializationError(f"sim: cannot build the simulated plant: {exc}") from exc
        p = self.plant
        self._frame = SensorFrame(t_s=0.0, seq=-1, accel_m_per_s2=p.accel_m_per_s2, valid=p.in_range[:4],
                                  base_accel_m_per_s2=p.base_accel_m_per_s2, link_faults=LinkFault.NONE)
        self._faults = sorted(p.settings.faults, key=lambda f: f.at_s)

    def _activate(self) -> None:
        self._force[:] = 0.0

    def _deactivate(self) -> None:
        self._force[:] = 0.0

    # faults (for supervisor tests) -------------------------------------------------------
    def inject_fault(self, kind: str, channel: int = 1, at_s: float | None = None, sensor: str = "plate") -> None:
        """Make sensor ``channel`` fail from simulated time ``at_s`` (default: the next read).

        ``kind`` is ``nan``, ``freeze``, ``dropout``, ``stale`` or ``range``; ``sensor`` is
        ``plate`` or ``floor`` (see SensorFault).
        """
        if self.plant is None:
            self.configure()
        t = self.plant.t_s + self.plant.period_s if at_s is None else at_s  # type: ignore[union-attr]
        self._faults = sorted(self._faults + [SensorFault(kind, channel, t, sensor)], key=lambda f: f.at_s)

    def clear_faults(self) -> None:
        """Sensors healthy again from the next read."""
        self._faults, self._active_faults, self._frozen, self._stale = [], [], {}, False

    # data --------------------------------------------------------------------------------
    def _read(self) -> SensorFrame:
        p = self.plant
        frame = self._frame
        if self._stale:
            return frame  # the frame stops updating: same seq, same values
        if self._started:
            p.step(self._force)  # type: ignore[union-attr]
        else:
            self._started = True
        frame.seq = p.n  # type: ignore[union-attr]
        frame.t_s = p.t_s  # type: ignore[union-attr]
        if self._faults and self._faults[0].at_s <= frame.t_s + 1e-12:
            self._activate_due(frame.t_s)
        if self._active_faults:
            self._apply_faults(frame)
        return frame

    def _activate_due(self, t: float) -> None:
        while self._faults and self._faults[0].at_s <= t + 1e-12:
            f = self._faults.pop(0)
            self._active_faults.append(f)
            if f.sensor == "floor":
                base = self._frame.base_accel_m_per_s2
                assert base is not None  # the sim always has floor sensors
                chans = range(4) if f.kind == "stale" else (f.channel - 1,)
                for c in chans:
                    self._frozen[4 + c] = float(base[c])
            elif f.kind == "freeze":
                self._frozen[f.channel - 1] = float(self._frame.accel_m_per_s2[f.channel - 1])

    def _apply_faults(self, frame: SensorFrame) -> None:
        rng = self.plant.range_m_per_s2  # type: ignore[union-attr]
        for f in self._active_faults:
            c = f.channel - 1
            if f.sensor == "floor":
                base = frame.base_accel_m_per_s2
                assert base is not None
                if f.kind == "nan":
                    base[c] = np.nan
                elif f.kind == "dropout":
                    base[c] = 0.0
                elif f.kind == "range":
                    base[c] = rng
                else:  # freeze one channel, or stale: all four stop updating
                    for k in (range(4) if f.kind == "stale" else (c,)):
                        base[k] = self._frozen[4 + k]
            elif f.kind == "range":
                frame.accel_m_per_s2[c] = rng
            elif f.kind == "nan":
                frame.accel_m_per_s2[c] = np.nan
            elif f.kind == "freeze":
                frame.accel_m_per_s2[c] = self._frozen[c]
            elif f.kind == "dropout":
                frame.accel_m_per_s2[c] = 0.0
                frame.valid[c] = False
            elif f.kind == "stale":
                self._stale = True

    def _write(self, command: ActuatorCommand) -> None:
        if not command.enable:
            self._force[:] = 0.0
            return
        f = command.force_N
        if getattr(f, "shape", None) != (4,):
            self._force[:] = 0.0
            raise DriverOperationError(f"sim: force command must have 4 values, got {np.shape(f)} "
                                       f"(seq {command.seq}); forces set to zero")
        # One sum finds NaN and inf (on plain floats: cheaper than any numpy call on four
        # values); such a command is refused and the actuators go to zero rather than letting
        # it into the plant's state.
        if not math.isfinite(sum(f.tolist())):
            self._force[:] = 0.0
            raise DriverOperationError(f"sim: non-finite force command {command.force_N!r} (seq {command.seq}); "
                                       "forces set to zero")
        self._force[:] = f
