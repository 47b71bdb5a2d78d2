"""The driver contract: lifecycle, typed frames with units, one exception family, lookup by name.

Modelled on python-can's BusABC (a small public API implemented once here, backends write
only the ``_``-prefixed hooks) and ros2_control's hardware lifecycle
(configure -> activate -> deactivate -> close).

Hot path: :meth:`Driver.read` returns the driver's own preallocated :class:`SensorFrame`,
refreshed in place on every call (no allocation per tick); a caller that keeps a frame across
ticks copies it with :meth:`SensorFrame.copy`. :meth:`Driver.write` takes an
:class:`ActuatorCommand` whose array the caller owns.
"""
from __future__ import annotations

import enum
import importlib
from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping

import numpy as np
from avis.errors import AvisError, InputError
from avis.plant.geometry import N_CHANNELS

__all__ = ["N_CHANNELS"]  # re-exported: drivers import the channel count from the contract


class DriverError(AvisError):
    """Base of every driver error. Catching this catches them all."""


class DriverInitializationError(DriverError, InputError):
    """The driver cannot be configured or activated: port missing, bus not up, bad settings."""


class DriverOperationError(DriverError):
    """A read or write failed while active: link lost, bus-off, port unplugged."""


class DriverTimeoutError(DriverOperationError):
    """No (complete) sensor frame arrived within the read timeout."""


class DriverStateError(DriverError):
    """A method was called in a lifecycle state that does not allow it (e.g. read before activate)."""


class LinkFault(enum.IntFlag):
    """Link-level problems a driver saw while producing a frame (reported to the supervisor)."""

    NONE = 0
    MISSING = 1  # a frame expected this tick did not arrive
    STALE = 2  # a rolling counter did not advance
    REORDERED = 4  # a counter went backwards or jumped
    CORRUPT = 8  # checksum / CRC failed
    BUS_ERROR = 16  # error frames, bus-off, port errors
    TIMEOUT = 32  # the read timed out


@dataclass(slots=True)
class SensorFrame:
    """One sample of the four collocated accelerometers.

    Attributes
    ----------
    t_s : float
        Sample time [s] on the driver's clock (simulated time for the sim driver).
    seq : int
        Sequence number, +1 per sample; a gap means samples were lost.
    accel_m_per_s2 : ndarray, shape (4,)
        Vertical acceleration at actuator points 1..4 [m/s^2] (recording columns y1..y4).
    valid : ndarray of bool, shape (4,)
        False where a channel's value must not be used (lost, corrupt, out of range at the source).
    base_accel_m_per_s2 : ndarray, shape (4,) or None
        Floor acceleration under springs 1..4 [m/s^2] where the driver has floor sensors (b1..b4).
    link_faults : LinkFault
        What the link layer noticed while assembling this frame.
    """

    t_s: float = 0.0
    seq: int = -1
    accel_m_per_s2: np.ndarray = field(default_factory=lambda: np.zeros(N_CHANNELS))
    valid: np.ndarray = field(default_factory=lambda: np.ones(N_CHANNELS, dtype=bool))
    base_accel_m_per_s2: np.ndarray | None = None
    link_faults: LinkFault = LinkFault.NONE

    def copy(self) -> "SensorFrame":
        return SensorFrame(self.t_s, self.seq, self.accel_m_per_s2.copy(), self.valid.copy(),
                           None if self.base_accel_m_per_s2 is None else self.base_accel_m_per_s2.copy(),
                           self.link_faults)


@dataclass(slots=True)
class ActuatorCommand:
    """Forces for the four actuator amplifiers.

    Attributes
    ----------
    force_N : ndarray, shape (4,)
        Commanded force of actuators 1..4 [N] (recording columns u1..u4).
    seq : int
        Sequence number of the tick that produced it.
    enable : bool
        False drops the amplifiers to zero output (and, on hardware, de-energises them).
    """

    force_N: np.ndarray = field(default_factory=lambda: np.zeros(N_CHANNELS))
    seq: int = 0
    enable: bool = True


class DriverState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"  # configured, not exchanging data
    ACTIVE = "active"
    CLOSED = "closed"


class Driver:
    """Base class of every driver.

    Subclasses implement ``_configure``, ``_activate``, ``_deactivate``, ``_close``, ``_read``
    and ``_write``; the public methods here enforce the lifecycle once. Every lifecycle method
    is idempotent: calling it in the state it leads to does nothing.
    """

    name: str = "abstract"
    #: The frozen settings dataclass this driver's options are checked against: field names are
    #: the option names (``--driver-opt KEY=VALUE``), annotations their types.
    options_class: ClassVar[type]

    def __init__(self) -> None:
        self._state = DriverState.UNCONFIGURED

    @classmethod
    def from_options(cls, cfg: Any = None, rate_hz: float | None = None,
                     options: Mapping[str, Any] | None = None) -> "Driver":
        """Build the driver from its options, as text (``--driver-opt``) or typed values.

        This is how the daemon and the command line build any driver by name (:func:`driver_class`):
        the options are converted and checked against :attr:`options_class` by
        :func:`~avis.drivers.options.settings_from_options`, then handed to :meth:`_from_settings`.

        Parameters
        ----------
        cfg : avis.config.PayloadConfig, optional
            The payload (default: the embedded default).
        rate_hz : float, optional
            Loop rate [Hz] (default: the payload's ``runtime.rate_hz``).
        options : mapping of option name -> value, optional

        Raises
        ------
        DriverInitializationError
            For an unknown option (the message lists the known ones) or a value of the wrong type.
        """
        from avis.drivers.options import settings_from_options  # options.py imports this module

        return cls._from_settings(cfg, rate_hz, settings_from_options(cls.options_class, options, cls.name))

    @classmethod
    def _from_settings(cls, cfg: Any, rate_hz: float | None, settings: Any) -> "Driver":
        """Construct from checked settings; a driver whose constructor differs overrides this."""
        return cls(cfg=cfg, rate_hz=rate_hz, settings=settings)  # type: ignore[call-arg]

    @property
    def state(self) -> DriverState:
        return self._state

    @property
    def has_base_sensors(self) -> bool:
        """True when frames carry floor accelerations (b1..b4)."""
        return False

    # lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        if self._state in (DriverState.INACTIVE, DriverState.ACTIVE):
            return
        if self._state is DriverState.CLOSED:
            raise DriverStateError(f"{self.name}: cannot configure a closed driver")
        self._configure()
        self._state = DriverState.INACTIVE

    def activate(self) -> None:
        if self._state is DriverState.ACTIVE:
            return
        self.configure()
        self._activate()
        self._state = DriverState.ACTIVE

    def deactivate(self) -> None:
        if self._state is not DriverState.ACTIVE:
            return
        try:
            self._deactivate()
        finally:
            self._state = DriverState.INACTIVE

    def close(self) -> None:
        if self._state is DriverState.CLOSED:
            return
        try:
            self.deactivate()
        finally:
            try:
                self._close()
            finally:
                self._state = DriverState.CLOSED

    def __enter__(self) -> "Driver":
        self.activate()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # data --------------------------------------------------------------------------------
    def read(self) -> SensorFrame:
        """The next sensor frame (the driver's preallocated object, refreshed in place)."""
        if self._state is not DriverState.ACTIVE:
            raise DriverStateError(f"{self.name}: read() needs an active driver (state {self._state.value})")
        return self._read()

    def write(self, command: ActuatorCommand) -> None:
        """Send forces to the amplifiers.

        Parameters
        ----------
        command : ActuatorCommand
            Forces of actuators 1..4 [N], the tick's sequence number and the enable flag; the
            caller owns the array (a driver copies or encodes it before returning).

        Raises
        ------
        DriverStateError
            When the driver is not active.
        DriverOperationError
            When the link fails while sending.
        """
        if self._state is not DriverState.ACTIVE:
            raise DriverStateError(f"{self.name}: write() needs an active driver (state {self._state.value})")
        self._write(command)

    # hooks -------------------------------------------------------------------------------
    def _configure(self) -> None:
        pass

    def _activate(self) -> None:
        pass

    def _deactivate(self) -> None:
        pass

    def _close(self) -> None:
        pass

    def _read(self) -> SensorFrame:  # pragma: no cover - abstract
        raise NotImplementedError

    def _write(self, command: ActuatorCommand) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


#: Driver name -> "module:Class", imported lazily so a missing vendor library breaks only its driver.
DRIVERS: dict[str, str] = {
    "sim": "avis.drivers.sim.driver:SimDriver",
    "can": "avis.drivers.can.driver:CanDriver",
    "serial": "avis.drivers.serial.driver:SerialDriver",
}


def driver_class(name: str) -> type[Driver]:
    """Look a driver class up by name.

    Parameters
    ----------
    name : str
        A key of :data:`DRIVERS` (``sim``, ``can``, ``serial``); its module is imported now.

    Returns
    -------
    type of Driver
        The class; build it with :meth:`Driver.from_options`.

    Raises
    ------
    DriverInitializationError
        For an unknown name (the message lists the known ones) or a driver whose module,
        or a vendor library it needs, cannot be imported.
    """
    try:
        target = DRIVERS[name]
    except KeyError:
        raise DriverInitializationError(f"unknown driver {name!r}; known: {', '.join(sorted(DRIVERS))}") from None
    module_name, _, cls_name = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise DriverInitializationError(f"driver {name!r} cannot be loaded: {exc}") from exc
    return getattr(module, cls_name)
