"""The CAN driver in lockstep with the emulated nodes: python-can's virtual bus in-process and
python-can's slcan interface on a pseudo-terminal; faults, watchdog, reconnect, options."""
from __future__ import annotations

import itertools
import threading

import can
import numpy as np
import pytest

from avis.config import load_payload
from avis.drivers.base import ActuatorCommand, DriverInitializationError, DriverOperationError, DriverTimeoutError, LinkFault
from avis.drivers.can import CanDriver, load_layout
from avis.drivers.emulators.can import CanNodeEmulator, SlcanTransport, VirtualTransport
from avis.drivers.emulators.core import Amplifiers, AmpState, make_plant
from avis.drivers.emulators.faults import Fault, FaultPlan
from avis.drivers.emulators.pty import PtyPort
from avis.drivers.sim.driver import SimDriver

RATE = 1000.0
ACCEL_LSB = 2.5e-6
FORCE_LSB = 4e-6
# Bus resolution plus one step of the sim plant's own 24-bit ADC (2 x 20 / 2^24 m/s^2): the
# bus also rounds the forces to 4 uN, which may move a reading across one ADC step.
TOL = ACCEL_LSB / 2 + 2 * 20.0 / 2**24
_names = (f"can-test-{i}" for i in itertools.count())


@pytest.fixture(scope="module")
def cfg():
    return load_payload()


def rig(cfg, faults=(), layout="classic", seed=3, **opts):
    channel = next(_names)
    # Wall-clock heartbeat watchdog relaxed (a loaded CI machine can deschedule this process for
    # longer than the firmware's 0.25 s and zero the forces mid-test); plant-time one as shipped.
    emu = CanNodeEmulator(make_plant(cfg, RATE, None, seed), load_layout(layout, True), RATE,
                          Amplifiers(watchdog_wall_s=5.0), faults=FaultPlan(tuple(faults)))
    transport = VirtualTransport(emu, channel)
    drv = CanDriver(rate_hz=RATE, settings={"interface": "virtual", "channel": channel, "layout": layout, "read_timeout_s": 0.005, **opts})
    drv.activate()
    return drv, emu, transport


def force(k: int) -> np.ndarray:
    return 0.5 * np.sin(2 * np.pi * 7.0 * k / RATE + np.arange(4))


def tick(drv, transport, k, cmd):
    """One lockstep tick: the node answers what was sent, the driver reads, then writes."""
    transport.service(0.0)
    try:
        frame = drv.read().copy()
    except DriverTimeoutError:
        frame = None
    cmd.force_N[:] = force(k)
    drv.write(cmd)
    return frame


@pytest.mark.parametrize("layout", ["classic", "fd"])
def test_lockstep_matches_the_sim_driver_sample_for_sample(cfg, layout):
    drv, emu, transport = rig(cfg, layout=layout)
    sim = SimDriver(cfg, RATE, seed=3)
    sim.activate()
    cmd = ActuatorCommand(np.zeros(4))
    try:
        for k in range(400):
            f = tick(drv, transport, k, cmd)
            s = sim.read()
            sim.write(cmd)
            assert f is not None and f.link_faults == LinkFault.NONE and f.valid.all()
            assert f.seq == k == s.seq and f.t_s == pytest.approx(k / RATE)
            # The bus carries the sim plant's readings to within the DBC's resolution.
            np.testing.assert_allclose(f.accel_m_per_s2, s.accel_m_per_s2, atol=TOL)
            np.testing.assert_allclose(f.base_accel_m_per_s2, s.base_accel_m_per_s2, atol=TOL)
        assert np.abs(s.accel_m_per_s2).max() > 1e-3  # the forces really moved the table
        ls = drv.link_status()
        assert ls["up"] and ls["samples"] == 400 and ls["corrupt"] == 0 and ls["timeouts"] == 0
        transport.service(0.0)
        np.testing.assert_allclose(emu.amps.force_N, force(399), atol=FORCE_LSB / 2 + 1e-12)
        assert drv.stats.amplifier_state == AmpState.ENABLED
    finally:
        drv.close()
        transport.close()


# kind, count, faults expected at the affected tick (None: read raises DriverTimeoutError)
CASES = [
    ("drop", LinkFault.MISSING | LinkFault.TIMEOUT),
    ("corrupt", LinkFault.CORRUPT | LinkFault.MISSING | LinkFault.TIMEOUT),
    ("garbage", LinkFault.CORRUPT),
    ("bus_error", LinkFault.BUS_ERROR),
    ("stale", LinkFault.STALE | LinkFault.MISSING | LinkFault.TIMEOUT),  # all invalid, flagged
]


@pytest.mark.parametrize("kind,expected", CASES)
def test_each_fault_is_flagged_at_its_sample_and_clears(cfg, kind, expected):
    S = 50
    drv, emu, transport = rig(cfg, [Fault(kind, S)])
    cmd = ActuatorCommand(np.zeros(4))
    try:
        flags = {}
        for k in range(S + 20):
            transport.service(0.0)
            try:
                flags[k] = drv.read().link_faults
            except DriverTimeoutError:
                flags[k] = None
            cmd.force_N[:] = force(k)
            drv.write(cmd)
        assert all(flags[k] == LinkFault.NONE for k in range(S))
        assert flags[S] == expected
        assert all(flags[k] == LinkFault.NONE for k in range(S + 2, S + 20))  # recovered
    finally:
        drv.close()
        transport.close()


def test_a_dropped_frame_invalidates_exactly_its_channels(cfg):
    drv, emu, transport = rig(cfg, [Fault("drop", 5)])
    cmd = ActuatorCommand(np.zeros(4))
    try:
        for k in range(5):
            tick(drv, transport, k, cmd)
        transport.service(0.0)
        f = drv.read()
        assert list(f.valid) == [False, False, True, True]  # ACCEL_12 was the dropped frame
        assert f.accel_m_per_s2[0] == 0.0
    finally:
        drv.close()
        transport.close()


@pytest.mark.parametrize("stall", [1, 3])
def test_a_sample_later_than_the_read_timeout_never_shifts_the_readings_against_the_ticks(cfg, stall):
    """The nodes answer late from tick S on (a loaded machine: their process was descheduled for
    longer than the read timeout): those reads time out, and the late samples arrive just before
    the next one. Each belongs to its own tick: every later reading must still be the sim
    driver's of the same tick, not the one before (which no counter would show afterwards)."""
    S = 40
    drv, emu, transport = rig(cfg)
    sim = SimDriver(cfg, RATE, seed=3)
    sim.activate()
    cmd = ActuatorCommand(np.zeros(4))
    outcome = {}
    try:
        for k in range(S + 40):
            if not S <= k < S + stall:
                transport.service(0.0)
            s = sim.read()
            try:
                f = drv.read()
            except DriverTimeoutError:
                outcome[k] = "timeout"
            else:
                outcome[k] = f.link_faults
                assert f.seq == k
                np.testing.assert_allclose(f.accel_m_per_s2, s.accel_m_per_s2, atol=TOL, err_msg=f"tick {k}")
            cmd.force_N[:] = force(k)
            drv.write(cmd)
            sim.write(cmd)
        lost = range(S, S + stall)
        assert all(outcome[k] == "timeout" for k in lost)
        assert all(outcome[k] == LinkFault.NONE for k in outcome if k not in lost)
        assert drv.stats.late_frames == stall * len(drv.layout.sensors)
    finally:
        drv.close()
        transport.close()


def test_duplicate_is_stale_and_delay_is_reordered(cfg):
    drv, emu, transport = rig(cfg, [Fault("duplicate", 10), Fault("delay", 20)])
    cmd = ActuatorCommand(np.zeros(4))
    seen = []
    try:
        for k in range(30):
            transport.service(0.0)
            try:
                seen.append((k, drv.read().link_faults))
            except DriverTimeoutError:
                seen.append((k, "timeout"))
            drv.write(cmd)
        faults = {k: v for k, v in seen if v != LinkFault.NONE}
        assert faults == {11: LinkFault.STALE, 20: "timeout", 22: LinkFault.REORDERED}
    finally:
        drv.close()
        transport.close()


def test_disable_and_close_leave_the_amplifiers_at_zero(cfg):
    drv, emu, transport = rig(cfg)
    cmd = ActuatorCommand(np.full(4, 1.0))
    for k in range(20):
        transport.service(0.0)
        drv.read()
        drv.write(cmd)
    transport.service(0.0)
    assert np.all(emu.amps.force_N == pytest.approx(1.0, abs=FORCE_LSB))
    cmd.enable = False
    drv.read()
    drv.write(cmd)
    transport.service(0.0)
    assert np.all(emu.amps.force_N == 0.0)
    cmd.enable = True
    cmd.force_N[:] = np.nan  # never put on the bus: zero and disabled instead
    drv.read()
    drv.write(cmd)
    transport.service(0.0)
    assert np.all(emu.amps.force_N == 0.0)
    drv.close()
    transport.service(0.0)
    assert emu.amps.state is AmpState.DISABLED and np.all(emu.amps.force_N == 0.0)
    transport.close()


class FlakyBus:
    """A virtual bus whose adapter can be pulled out: every call then fails like a dead USB-CAN."""

    unplugged = False

    def __init__(self, **kwargs):
        if FlakyBus.unplugged:
            raise can.CanInitializationError("no such device")
        self.bus = can.Bus(**kwargs)

    def send(self, msg, timeout=None):
        if FlakyBus.unplugged:
            raise can.CanOperationError("device gone")
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        if FlakyBus.unplugged:
            raise can.CanOperationError("device gone")
        return self.bus.recv(timeout)

    def shutdown(self):
        self.bus.shutdown()


def test_link_loss_raises_and_the_next_reads_reconnect(cfg):
    channel = next(_names)
    emu = CanNodeEmulator(make_plant(cfg, RATE, None, 1), load_layout(), RATE, Amplifiers(watchdog_wall_s=5.0))
    transport = VirtualTransport(emu, channel)
    FlakyBus.unplugged = False
    drv = CanDriver(rate_hz=RATE, settings={"interface": "virtual", "channel": channel, "read_timeout_s": 0.005, "reconnect_interval_s": 0.01},
                    bus_factory=FlakyBus)
    drv.activate()
    cmd = ActuatorCommand(np.zeros(4))
    try:
        for _ in range(5):
            transport.service(0.0)
            drv.read()
            drv.write(cmd)
        FlakyBus.unplugged = True
        transport.service(0.0)
        with pytest.raises(DriverOperationError, match="receiving failed.*device gone"):
            drv.read()
        assert drv.last_faults == LinkFault.BUS_ERROR
        with pytest.raises(DriverOperationError, match="is down"):
            drv.write(cmd)
        with pytest.raises(DriverOperationError, match="cannot open|is down"):
            drv.read()
        FlakyBus.unplugged = False
        frame = None
        for _ in range(20):  # reads reopen within reconnect_interval_s and resync the node
            try:
                transport.service(0.0)
                frame = drv.read()
                break
            except (DriverOperationError, DriverTimeoutError):
                transport.service(0.005)
        assert frame is not None and frame.link_faults == LinkFault.NONE
        assert drv.stats.reconnects == 1
    finally:
        FlakyBus.unplugged = False
        drv.close()
        transport.close()


def test_options_are_checked_and_named():
    with pytest.raises(DriverInitializationError, match="unknown option 'chanel'.*known: interface, channel"):
        CanDriver(rate_hz=RATE, settings={"chanel": "can0"})
    with pytest.raises(DriverInitializationError, match="option 'read_timeout_s' must be a number"):
        CanDriver(rate_hz=RATE, settings={"read_timeout_s": "soon"})
    with pytest.raises(DriverInitializationError, match="option 'floor_sensors' must be true or false"):
        CanDriver(rate_hz=RATE, settings={"floor_sensors": "maybe"})
    with pytest.raises(DriverInitializationError, match="'layout' must be one of classic, fd"):
        CanDriver(rate_hz=RATE, settings={"layout": "flexray"})
    drv = CanDriver(rate_hz=RATE, settings={"interface": "no-such-interface"})
    with pytest.raises(DriverInitializationError, match="cannot open no-such-interface"):
        drv.configure()
    assert CanDriver(rate_hz=RATE, settings={"floor_sensors": "false"}).has_base_sensors is False


@pytest.mark.parametrize("layout", ["classic", "fd"])
def test_slcan_on_a_pty_through_python_cans_own_interface(cfg, tmp_path, layout):
    link = tmp_path / "slcan"
    emu = CanNodeEmulator(make_plant(cfg, RATE, None, 2), load_layout(layout), RATE, Amplifiers(watchdog_wall_s=5.0))
    transport = SlcanTransport(emu, PtyPort(link))
    stop = threading.Event()
    th = threading.Thread(target=lambda: [transport.service(0.005) for _ in iter(stop.is_set, True)], daemon=True)
    th.start()
    drv = CanDriver(rate_hz=RATE, settings={"interface": "slcan", "channel": str(link), "read_timeout_s": 0.5,
                                            "layout": layout})
    sim = SimDriver(cfg, RATE, seed=2)
    sim.activate()
    cmd = ActuatorCommand(np.zeros(4))
    try:
        drv.activate()
        for k in range(100):
            f = drv.read()
            s = sim.read()
            assert f.link_faults == LinkFault.NONE and f.seq == k
            np.testing.assert_allclose(f.accel_m_per_s2, s.accel_m_per_s2, atol=TOL)
            cmd.force_N[:] = force(k)
            drv.write(cmd)
            sim.write(cmd)
    finally:
        drv.close()
        stop.set()
        th.join(2)
        transport.port.close()


def test_option_text_parsing():
    from avis.drivers.options import parse_option_text

    assert parse_option_text("interface=slcan, channel=/dev/ttyACM0") == {"interface": "slcan",
                                                                         "channel": "/dev/ttyACM0"}
    assert parse_option_text("") == {}
    with pytest.raises(DriverInitializationError, match="'bitrate' is not key=value"):
        parse_option_text("bitrate")


def _no_python_can_config(monkeypatch, tmp_path):
    """No ~/.canrc, no can.ini here, no CAN_* variables: python-can knows no bus."""
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)


def test_python_cans_own_configuration_is_honoured(monkeypatch, tmp_path):
    """No interface or channel given: the driver opens what ``can.Bus()`` would."""
    _no_python_can_config(monkeypatch, tmp_path)
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-the-environment")
    peer = can.Bus(interface="virtual", channel="from-the-environment")
    drv = CanDriver(rate_hz=RATE, settings={"read_timeout_s": 0.005})
    try:
        drv.activate()
        drv.write(ActuatorCommand(force_N=np.zeros(4)))
        got = [peer.recv(0.5) for _ in range(2)]
        assert all(m is not None for m in got), "the driver's frames reach the bus python-can's configuration names"
    finally:
        drv.close()
        peer.shutdown()


def test_no_bus_is_a_clear_start_up_error(monkeypatch, tmp_path):
    _no_python_can_config(monkeypatch, tmp_path)
    drv = CanDriver(rate_hz=RATE)
    with pytest.raises(DriverInitializationError, match="python-can's configured interface.*interface=") as info:
        drv.activate()
    assert drv.state.name != "ACTIVE"
    del info
    drv = CanDriver(rate_hz=RATE, settings={"interface": "socketcan", "channel": "avis-no-such-can9"})
    with pytest.raises(DriverInitializationError, match="socketcan 'avis-no-such-can9'"):
        drv.activate()


@pytest.mark.parametrize("layout, floor, rate, interface, outcome", [
    ("classic", True, 2000.0, "slcan", "refused"),  # 163 % of a 1 Mbit/s bus
    ("classic", True, 2000.0, "virtual", "warned"),  # no bit rate on the virtual bus
    ("classic", True, 1000.0, "slcan", "warned"),  # 82 %: over the 70 % rule
    ("classic", False, 500.0, "slcan", "quiet"),  # 29 %
    ("fd", True, 2000.0, "slcan", "quiet"),  # 37 %
])
def test_the_bus_load_is_checked_at_start_before_anything_opens(layout, floor, rate, interface, outcome, caplog):
    opened = []
    settings = {"interface": interface, "channel": "nowhere", "layout": layout, "floor_sensors": floor}
    with caplog.at_level("WARNING", logger="avis.drivers.can.driver"):
        if outcome == "refused":
            with pytest.raises(DriverInitializationError) as exc:
                CanDriver(rate_hz=rate, settings=settings, bus_factory=lambda **kw: opened.append(kw))
            msg = str(exc.value)
            assert "163 %" in msg and "--rate <= 1216 Hz" in msg and "layout=fd" in msg
        else:
            drv = CanDriver(rate_hz=rate, settings=settings, bus_factory=lambda **kw: opened.append(kw))
            assert (drv.bus_load > 0.7) == (outcome == "warned")
    assert opened == []  # found before the bus was touched
    assert any("design rule" in r.message for r in caplog.records) == (outcome == "warned")
    if outcome == "refused":  # the same layout on an emulated link: warned, not refused
        CanDriver(rate_hz=rate, settings={**settings, "emulated_bus": True}, bus_factory=lambda **kw: None)
