"""The driver contract (avis.drivers.base), checked on every registered driver the same way.

Each driver is built by name through the registry and ``from_options`` with text options, as
the daemon builds it: ``sim`` alone, ``can`` on python-can's virtual bus against the emulated
nodes, ``serial`` through pyserial on a pseudo-terminal against the emulated DAQ board (both
emulators serviced by a thread, so the driver's reads wait for real answers).
"""
from __future__ import annotations

import itertools
import threading
from typing import Any, Callable

import numpy as np
import pytest

from avis.config import load_payload
from avis.drivers.base import (DRIVERS, N_CHANNELS, ActuatorCommand, Driver, DriverInitializationError, DriverState,
                               DriverStateError, LinkFault, SensorFrame, driver_class)
from avis.drivers.can import load_layout
from avis.drivers.emulators.can import CanNodeEmulator, VirtualTransport
from avis.drivers.emulators.core import Amplifiers, make_plant
from avis.drivers.emulators.pty import PtyPort
from avis.drivers.emulators.serial import BoardTransport, SerialBoardEmulator

RATE_HZ = 1000.0
_channels = (f"contract-{i}" for i in itertools.count())


class Rig:
    """A driver (not yet configured) and, for a link driver, its emulator on a service thread."""

    def __init__(self, cfg: Any, name: str, tmp_path: Any) -> None:
        self.name, self.cfg, self._stop = name, cfg, threading.Event()
        self._service: Callable[[], None] | None = None
        self._close: Callable[[], None] = lambda: None
        if name == "sim":
            self.options = {"seed": "2"}
        elif name == "can":
            channel = next(_channels)
            emu = CanNodeEmulator(make_plant(cfg, RATE_HZ, None, 2), load_layout("classic", True), RATE_HZ,
                                  Amplifiers(watchdog_wall_s=5.0))  # relaxed: a loaded CI machine
            transport = VirtualTransport(emu, channel)
            self._service, self._close = lambda: transport.service(0.001), transport.close
            self.options = {"interface": "virtual", "channel": channel, "read_timeout_s": "0.2"}
        elif name == "serial":
            board = SerialBoardEmulator(make_plant(cfg, RATE_HZ, None, 2), RATE_HZ, Amplifiers(watchdog_wall_s=5.0))
            transport = BoardTransport(board, PtyPort(tmp_path / "daq"))
            self._service, self._close = lambda: transport.service(0.002), transport.port.close
            self.options = {"port": str(tmp_path / "daq"), "read_timeout_s": "0.2"}
        else:  # pragma: no cover - a new driver needs its rig here
            raise AssertionError(f"no contract rig for driver {name!r}")
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while self._service is not None and not self._stop.is_set():
            self._service()

    def driver(self) -> Driver:
        return driver_class(self.name).from_options(self.cfg, RATE_HZ, self.options)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._close()


@pytest.fixture(scope="module")
def cfg():
    return load_payload()


@pytest.fixture(params=sorted(DRIVERS))
def rig(request, cfg, tmp_path):
    r = Rig(cfg, request.param, tmp_path)
    yield r
    r.close()


def _refused(drv: Driver) -> None:
    with pytest.raises(DriverStateError, match="active"):
        drv.read()
    with pytest.raises(DriverStateError, match="active"):
        drv.write(ActuatorCommand(np.zeros(N_CHANNELS)))


def test_lifecycle_is_ordered_and_idempotent(rig):
    drv = rig.driver()
    assert drv.name == rig.name and drv.state is DriverState.UNCONFIGURED
    _refused(drv)
    drv.configure()
    drv.configure()
    assert drv.state is DriverState.INACTIVE
    _refused(drv)
    drv.activate()
    drv.activate()
    assert drv.state is DriverState.ACTIVE
    drv.write(ActuatorCommand(np.zeros(N_CHANNELS)))
    assert isinstance(drv.read(), SensorFrame)
    drv.deactivate()
    drv.deactivate()
    assert drv.state is DriverState.INACTIVE
    _refused(drv)
    drv.activate()  # a deactivated driver can run again
    assert drv.read().accel_m_per_s2.shape == (N_CHANNELS,)
    drv.close()
    drv.close()
    assert drv.state is DriverState.CLOSED
    _refused(drv)
    for again in (drv.configure, drv.activate):
        with pytest.raises(DriverStateError, match="closed"):
            again()
    drv.deactivate()  # nothing to do: never an error


def test_context_manager_activates_and_always_closes(rig):
    with rig.driver() as drv:
        assert drv.state is DriverState.ACTIVE
        drv.read()
    assert drv.state is DriverState.CLOSED
    drv = rig.driver()
    with pytest.raises(RuntimeError, match="inside"):
        with drv:
            raise RuntimeError("inside the block")
    assert drv.state is DriverState.CLOSED


def test_close_without_activation(rig):
    drv = rig.driver()
    drv.close()
    assert drv.state is DriverState.CLOSED


def test_frames_have_the_contract_types_and_units(rig, cfg):
    """Frame fields have their types and shapes; seq counts samples and t_s = seq / rate; a
    1 N step on every actuator moves every collocated sensor by 4 N / m in one sample
    (M^-1 Fu of eq. 20 for pure heave with the centre of mass at the centroid)."""
    with rig.driver() as drv:
        cmd = ActuatorCommand(np.zeros(N_CHANNELS))
        frames = []
        for k in range(40):
            f = drv.read()
            frames.append(f.copy())
            cmd.seq = k
            drv.write(cmd)
        before = drv.read().copy()
        cmd.force_N[:] = 1.0
        drv.write(cmd)
        after = drv.read().copy()
    for f in frames + [before, after]:
        assert isinstance(f.seq, int) and isinstance(f.t_s, float)
        assert f.accel_m_per_s2.shape == (N_CHANNELS,) and f.accel_m_per_s2.dtype == np.float64
        assert f.valid.shape == (N_CHANNELS,) and f.valid.dtype == np.bool_ and f.valid.all()
        assert isinstance(f.link_faults, LinkFault) and f.link_faults == LinkFault.NONE
        assert (f.base_accel_m_per_s2 is not None) == drv.has_base_sensors
        if f.base_accel_m_per_s2 is not None:
            assert f.base_accel_m_per_s2.shape == (N_CHANNELS,)
        assert np.all(np.abs(f.accel_m_per_s2) < cfg.section("sensors")["range_m_per_s2"])
        assert f.t_s == pytest.approx(f.seq / RATE_HZ, abs=1e-9)
    seqs = [f.seq for f in frames + [before, after]]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    expected = 4.0 / cfg.table.mass_kg
    np.testing.assert_allclose(after.accel_m_per_s2 - before.accel_m_per_s2, expected, rtol=0.03)


#: driver -> (an option with a value of the wrong type, what the error says)
MISTYPED = {"sim": ("seed", "two", "must be an integer"), "can": ("read_timeout_s", "soon", "must be a number"),
            "serial": ("read_timeout_s", "soon", "must be a number")}


def test_unknown_and_mistyped_options_are_refused_by_name(rig):
    cls = driver_class(rig.name)
    with pytest.raises(DriverInitializationError, match=rf"{rig.name}: unknown option 'bogus' \(known: "):
        cls.from_options(rig.cfg, RATE_HZ, {**rig.options, "bogus": "1"})
    key, value, why = MISTYPED[rig.name]
    with pytest.raises(DriverInitializationError, match=rf"{rig.name}: option '{key}' {why}, got '{value}'"):
        cls.from_options(rig.cfg, RATE_HZ, {**rig.options, key: value})


def test_unknown_driver_lists_the_known_ones():
    with pytest.raises(DriverInitializationError, match="unknown driver 'usb'; known: can, serial, sim"):
        driver_class("usb")
