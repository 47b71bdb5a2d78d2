"""The serial driver through pyserial on a pseudo-terminal, against the emulated DAQ board."""
from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from avis.config import load_payload
from avis.drivers.base import ActuatorCommand, DriverInitializationError, DriverOperationError, DriverTimeoutError, LinkFault
from avis.drivers.emulators.serial import BoardTransport, SerialBoardEmulator
from avis.drivers.emulators.core import Amplifiers, AmpState, make_plant
from avis.drivers.emulators.faults import Fault, FaultPlan
from avis.drivers.emulators.pty import PtyPort
from avis.drivers.serial import SerialDriver
from avis.drivers.serial import protocol as p
from avis.drivers.sim.driver import SimDriver

RATE = 1000.0
TOL = 2.5e-6 / 2 + 2 * 20.0 / 2**24  # protocol LSB / 2 + one step of the sim plant's ADC


@pytest.fixture(scope="module")
def cfg():
    return load_payload()


class Rig:
    """Board emulator on a pty serviced by a thread, and the driver on the other end."""

    def __init__(self, cfg, tmp_path, faults=(), seed=4, **opts):
        self.link = tmp_path / "daq"
        # The wall-clock heartbeat watchdog relaxed: a loaded CI machine can deschedule this
        # process for longer than the firmware's 0.25 s, which would zero the forces mid-test and
        # show up as a reading mismatch far from the fault under test. Plant-time watchdog as shipped.
        self.board = SerialBoardEmulator(make_plant(cfg, RATE, None, seed), RATE, Amplifiers(watchdog_wall_s=5.0),
                                         faults=FaultPlan(tuple(faults)))
        self.transport = BoardTransport(self.board, PtyPort(self.link))
        self._stop = threading.Event()
        self.paused = threading.Event()  # set: the board is descheduled (bytes wait in the pty)
        self.idle = threading.Event()  # the board has seen `paused`
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()
        self.drv = SerialDriver(rate_hz=RATE, settings={"port": str(self.link), "read_timeout_s": 0.2,
                                                        "reconnect_interval_s": 0.02, **opts})
        self.drv.activate()

    def _serve(self):
        while not self._stop.is_set():
            if self.paused.is_set():
                self.idle.set()
                self._stop.wait(0.002)
                continue
            self.idle.clear()
            self.transport.service(0.005)

    def close(self):
        self.drv.close()
        # Let the board take the last bytes (the disabling heartbeat) before it stops.
        for _ in range(200):
            if self.board.amps.state is not AmpState.ENABLED:
                break
            self._stop.wait(0.005)
        self._stop.set()
        self._thread.join(2)
        self.transport.port.close()


def force(k):
    return 0.5 * np.sin(2 * np.pi * 7.0 * k / RATE + np.arange(4))


def test_lockstep_matches_the_sim_driver(cfg, tmp_path):
    rig = Rig(cfg, tmp_path)
    sim = SimDriver(cfg, RATE, seed=4)
    sim.activate()
    cmd = ActuatorCommand(np.zeros(4))
    try:
        for k in range(300):
            f = rig.drv.read()
            s = sim.read()
            assert f.link_faults == LinkFault.NONE and f.valid.all() and f.seq == k
            np.testing.assert_allclose(f.accel_m_per_s2, s.accel_m_per_s2, atol=TOL)
            np.testing.assert_allclose(f.base_accel_m_per_s2, s.base_accel_m_per_s2, atol=TOL)
            cmd.force_N[:] = force(k)
            rig.drv.write(cmd)
            sim.write(cmd)
        assert np.abs(s.accel_m_per_s2).max() > 1e-3
        assert rig.drv.stats.amplifier_state == AmpState.ENABLED
    finally:
        rig.close()
    assert rig.board.amps.state is AmpState.DISABLED  # close() disabled the amplifiers


@pytest.mark.parametrize("stall", [1, 3])
def test_a_sample_later_than_the_read_timeout_never_shifts_the_readings_against_the_ticks(cfg, tmp_path, stall):
    """The board stalls for longer than the read timeout from tick S on (a loaded machine): those
    ticks' reads time out, and their samples arrive late, together with the next one. A late
    sample belongs to its own tick, not the next: every later reading must still be the sim
    driver's of the same tick (a one-sample shift would pair every reading with the previous
    tick's force, and no counter would show it afterwards)."""
    S = 30
    rig = Rig(cfg, tmp_path, read_timeout_s=0.05)
    sim = SimDriver(cfg, RATE, seed=4)
    sim.activate()
    cmd = ActuatorCommand(np.zeros(4))
    outcome = {}
    try:
        for k in range(S + 60):
            s = sim.read()
            try:
                f = rig.drv.read()
            except DriverTimeoutError:
                outcome[k] = "timeout"
            else:
                outcome[k] = f.link_faults
                assert f.seq == k
                np.testing.assert_allclose(f.accel_m_per_s2, s.accel_m_per_s2, atol=TOL, err_msg=f"tick {k}")
            if k == S - 1:
                rig.paused.set()  # command S-1, which asks for sample S, waits in the pty
                assert rig.idle.wait(2)
            elif k == S + stall - 1:
                rig.paused.clear()
            cmd.force_N[:] = force(k)
            rig.drv.write(cmd)
            sim.write(cmd)
    finally:
        rig.close()
    lost = range(S, S + stall)
    assert all(outcome[k] == "timeout" for k in lost)
    assert all(outcome[k] == LinkFault.NONE for k in outcome if k not in lost)
    assert rig.drv.stats.late_frames == stall


def test_a_board_that_missed_a_command_is_re_anchored_not_timed_out_for_ever(cfg, tmp_path):
    """A command the board never decoded (bytes torn on the line) asks for no sample: the board
    is then one sample behind the ticks for good, and every sample after the timeout looks late.
    One late-only read can be a second late tick; after two in a row the driver takes the newest
    (held: STALE) and counts on from it, so the link recovers instead of timing out every tick."""
    S = 20
    rig = Rig(cfg, tmp_path, read_timeout_s=0.05)
    cmd = ActuatorCommand(np.zeros(4))
    outcome = {}
    try:
        link = rig.drv._link
        real_write = link.write
        for k in range(S + 20):
            try:
                f = rig.drv.read()
                outcome[k] = f.link_faults
                assert f.seq == k
            except DriverTimeoutError:
                outcome[k] = "timeout"
            if k == S - 1:  # this tick's COMMAND is torn: the board sees a CRC error
                link.write = lambda data: real_write(data[:-1] + bytes([data[-1] ^ 0xFF]))
            rig.drv.write(cmd)
            link.write = real_write
    finally:
        rig.close()
    assert outcome[S] == outcome[S + 1] == "timeout" and outcome[S + 2] == LinkFault.STALE
    assert all(outcome[k] == LinkFault.NONE for k in outcome if k not in (S, S + 1, S + 2))
    assert rig.board.decoder.crc_errors == 1 and rig.drv.stats.late_frames == 2


# kind -> what the driver reports at the affected sample: a flag set, or "timeout" (read raised)
LOST = LinkFault.TIMEOUT | LinkFault.MISSING
CASES = {
    "drop": ("timeout", LinkFault.NONE),  # nothing arrived: DriverTimeoutError
    "corrupt": (LOST | LinkFault.CORRUPT, None),  # something arrived and failed: a flagged, invalid frame
    "stale": (LOST | LinkFault.STALE, None),
    "garbage": (LinkFault.CORRUPT, None),
}


@pytest.mark.parametrize("kind", sorted(CASES))
def test_each_fault_is_reported_at_its_sample_and_clears(cfg, tmp_path, kind):
    S = 40
    rig = Rig(cfg, tmp_path, [Fault(kind, S)], read_timeout_s=0.05)
    cmd = ActuatorCommand(np.zeros(4))
    seen, lost_valid = {}, {}
    try:
        for k in range(S + 15):
            try:
                f = rig.drv.read()
                seen[k] = f.link_faults
                lost_valid[k] = f.valid.any()
            except DriverTimeoutError:
                seen[k] = ("timeout", rig.drv.last_faults)
            rig.drv.write(cmd)
    finally:
        rig.close()
    assert all(seen[k] == LinkFault.NONE for k in range(S))
    expected, extra = CASES[kind]
    if expected == "timeout":
        assert seen[S][0] == "timeout" and seen[S][1] & LinkFault.TIMEOUT and (seen[S][1] & extra) == extra
    else:
        assert seen[S] == expected
        if expected & LinkFault.MISSING:
            assert not lost_valid[S]
    assert all(seen[k] == LinkFault.NONE for k in range(S + 2, S + 15))


def test_a_late_sample_costs_its_own_tick_only(cfg, tmp_path):
    """The emulator's ``late`` fault (sample held, sent just before the next): its tick times
    out, the late sample is dropped, and the readings stay the sim driver's tick for tick."""
    rig = Rig(cfg, tmp_path, [Fault("late", 25), Fault("late", 40, count=2)], read_timeout_s=0.05)
    sim = SimDriver(cfg, RATE, seed=4)
    sim.activate()
    cmd = ActuatorCommand(np.zeros(4))
    timeouts = []
    try:
        for k in range(60):
            s = sim.read()
            try:
                f = rig.drv.read()
                assert f.link_faults == LinkFault.NONE and f.seq == k
                np.testing.assert_allclose(f.accel_m_per_s2, s.accel_m_per_s2, atol=TOL, err_msg=f"tick {k}")
            except DriverTimeoutError:
                timeouts.append(k)
            cmd.force_N[:] = force(k)
            rig.drv.write(cmd)
            sim.write(cmd)
    finally:
        rig.close()
    assert timeouts == [25, 40, 41] and rig.drv.stats.late_frames == 3


def test_duplicate_is_stale_delay_is_reordered(cfg, tmp_path):
    rig = Rig(cfg, tmp_path, [Fault("duplicate", 10), Fault("delay", 20)], read_timeout_s=0.05)
    cmd = ActuatorCommand(np.zeros(4))
    seen = {}
    try:
        for k in range(30):
            try:
                seen[k] = rig.drv.read().link_faults
            except DriverTimeoutError:
                seen[k] = "timeout"
            rig.drv.write(cmd)
    finally:
        rig.close()
    assert {k: v for k, v in seen.items() if v != LinkFault.NONE} == {
        11: LinkFault.STALE, 20: "timeout", 22: LinkFault.REORDERED}


def test_silent_board_times_out_then_recovers(cfg, tmp_path):
    rig = Rig(cfg, tmp_path, [Fault("silent", 20, seconds=0.15)], read_timeout_s=0.03)
    cmd = ActuatorCommand(np.zeros(4))
    outcome = []
    try:
        for k in range(40):
            try:
                outcome.append(rig.drv.read().link_faults)
            except DriverTimeoutError:
                outcome.append("timeout")
            rig.drv.write(cmd)
    finally:
        rig.close()
    assert outcome[:20] == [LinkFault.NONE] * 20
    n_timeouts = outcome.count("timeout")
    assert outcome[20] == "timeout" and 3 <= n_timeouts <= 8
    assert outcome[-10:] == [LinkFault.NONE] * 10


def test_unplugged_port_raises_then_reconnects(cfg, tmp_path):
    rig = Rig(cfg, tmp_path, [Fault("unplug", 15, seconds=0.2)], read_timeout_s=0.05)
    cmd = ActuatorCommand(np.zeros(4))
    errors, clean_after = [], 0
    try:
        for k in range(60):
            try:
                f = rig.drv.read()
                if errors:
                    clean_after += f.link_faults == LinkFault.NONE
            except DriverOperationError as exc:  # includes DriverTimeoutError
                errors.append(exc)
            try:
                rig.drv.write(cmd)
            except DriverOperationError:
                pass
        assert any("Input/output error" in str(e) or "read failed" in str(e) or "reading failed" in str(e)
                   for e in errors), errors[:3]
        assert rig.drv.stats.reconnects == 1 and clean_after >= 20
    finally:
        rig.close()


def test_missing_port_and_bad_options_are_named(tmp_path):
    drv = SerialDriver(rate_hz=RATE, settings={"port": str(tmp_path / "nothing")})
    with pytest.raises(DriverInitializationError, match="cannot open .*nothing"):
        drv.configure()
    with pytest.raises(DriverInitializationError, match="unknown option 'baud'"):
        SerialDriver(rate_hz=RATE, settings={"baud": "9600"})
    with pytest.raises(DriverInitializationError, match="'baudrate' must be > 0"):
        SerialDriver(rate_hz=RATE, settings={"baudrate": "0"})


@pytest.fixture(scope="module")
def raw_port(tmp_path_factory):
    port = PtyPort(tmp_path_factory.mktemp("raw") / "daq")
    drv = SerialDriver(rate_hz=RATE, settings={"port": str(port.link_path), "read_timeout_s": 0.002})
    drv.activate()
    yield port, drv
    drv.close()
    port.close()


def _sensor_values(stream: bytes) -> set[float]:
    dec = p.StreamDecoder(accept=(p.SENSOR,))
    dec.feed(stream)
    out = set()
    while (fr := dec.next_frame()) is not None:
        out.update(p.decode_sensor(fr)[1])
    return out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(chunks=st.lists(st.one_of(st.binary(max_size=50),
                                 st.builds(lambda s, v: p.encode_sensor(s, [v, -v, 2 * v, 0.5], [0.0] * 4),
                                           st.integers(0, 0xFFFF), st.floats(-10, 10, allow_nan=False))),
                       max_size=6))
def test_driver_uses_nothing_that_fails_its_checks(raw_port, chunks):
    port, drv = raw_port
    port.read(0.0)  # whatever the driver sent
    stream = b"".join(chunks)
    port.write(stream)
    try:
        f = drv.read()
    except DriverTimeoutError:
        return
    good = _sensor_values(stream)
    for ch in range(4):
        if f.valid[ch]:
            assert f.accel_m_per_s2[ch] in good
    if not good:
        assert not f.valid.any() and f.link_faults & LinkFault.MISSING
    # Drain what a later example must not see.
    while True:
        try:
            drv.read()
        except DriverTimeoutError:
            break
