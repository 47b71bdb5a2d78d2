"""The emulated hardware: amplifier watchdog, fault schedule, slcan line codec, pty port."""
from __future__ import annotations

import os

import can
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from avis.drivers.emulators.can import parse_slcan_line, slcan_line
from avis.drivers.emulators.core import Amplifiers, AmpState
from avis.drivers.emulators.faults import Fault, FaultPlan
from avis.drivers.emulators.pty import PtyPort


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_amplifiers_need_an_enabling_heartbeat():
    amps = Amplifiers(watchdog_s=0.05, watchdog_wall_s=1.0, clock=FakeClock())
    amps.command(np.ones(4), 0, True)
    assert np.all(amps.output(0.0) == 0) and amps.state is AmpState.DISABLED
    amps.heartbeat(0, True, 0.0)
    amps.command(np.ones(4), 1, True)
    assert np.all(amps.output(0.001) == 1.0) and amps.state is AmpState.ENABLED


def test_amplifiers_drop_to_zero_when_heartbeats_stop_in_plant_time():
    amps = Amplifiers(watchdog_s=0.05, watchdog_wall_s=10.0, clock=FakeClock())
    amps.heartbeat(0, True, 0.0)
    for k in range(1, 60):  # commands keep coming at 1 kHz, heartbeats do not
        amps.command(np.full(4, 2.0), k % 16, True)
        out = amps.output(k * 1e-3)
    assert amps.state is AmpState.WATCHDOG and np.all(out == 0)
    # A repeated heartbeat counter is no proof of life; a new one re-arms.
    amps.heartbeat(0, True, 0.06)
    assert amps.state is AmpState.WATCHDOG
    amps.heartbeat(1, True, 0.06)
    amps.command(np.full(4, 2.0), 5, True)
    assert np.all(amps.output(0.061) == 2.0)


def test_amplifiers_drop_to_zero_when_the_controller_goes_silent():
    clock = FakeClock()
    amps = Amplifiers(watchdog_s=10.0, watchdog_wall_s=0.25, clock=clock)
    amps.heartbeat(0, True, 0.0)
    amps.command(np.full(4, 3.0), 0, True)
    assert np.all(amps.output(0.0) == 3.0)
    clock.t = 0.3  # nothing arrived for 0.3 s of wall time
    assert np.all(amps.output(0.0) == 0) and amps.state is AmpState.WATCHDOG


def test_rejected_or_repeated_commands_give_zero_force():
    amps = Amplifiers(clock=FakeClock())
    amps.heartbeat(0, True, 0.0)
    amps.command(np.full(4, 1.0), 3, True)
    amps.command(np.full(4, 1.0), 3, True)  # counter did not advance
    assert np.all(amps.output(0.0) == 0) and amps.command_errors == 1
    amps.command(np.array([1.0, np.nan, 0, 0]), 4, True)
    assert np.all(amps.output(0.0) == 0)
    amps.command(np.full(4, 1.0), 5, False)  # enable bit off
    assert np.all(amps.output(0.0) == 0)


def test_fault_parse_and_schedule():
    assert Fault.parse("drop:100:3") == Fault("drop", 100, 3)
    assert Fault.parse("silent:50:0.2") == Fault("silent", 50, 1, 0.2)
    with pytest.raises(ValueError, match="unknown fault kind 'melt'"):
        Fault.parse("melt:1")
    with pytest.raises(ValueError, match="expected kind:at_sample"):
        Fault.parse("drop")
    plan = FaultPlan((Fault("drop", 10, 2),))
    assert [plan.active("drop", n) is not None for n in range(9, 13)] == [False, True, True, False]
    assert [e["sample"] for e in plan.log] == [10, 11]


@settings(max_examples=100, deadline=None)
@given(fid=st.integers(0, 0x7FF), data=st.binary(max_size=8))
def test_slcan_line_round_trip(fid, data):
    msg = can.Message(arbitration_id=fid, is_extended_id=False, data=data)
    line = slcan_line(msg)
    assert line.endswith(b"\r")
    back = parse_slcan_line(line[:-1])
    assert back.arbitration_id == fid and bytes(back.data) == data


@settings(max_examples=200, deadline=None)
@given(line=st.binary(max_size=40))
def test_slcan_parser_never_crashes_on_noise(line):
    line = line.replace(b"\r", b"")
    try:
        out = parse_slcan_line(line)
    except (ValueError, IndexError):
        return
    assert out is None or isinstance(out, (bytes, can.Message))


def test_pty_port_unplug_and_plug_keep_the_path(tmp_path):
    link = tmp_path / "tty"
    port = PtyPort(link)
    first = os.path.realpath(link)
    fd = os.open(link, os.O_RDWR | os.O_NOCTTY)
    os.write(fd, b"hello")
    assert port.read(1.0) == b"hello"
    port.unplug()
    assert not link.exists()
    try:  # the controller's end sees the device vanish: EIO, or end of file
        assert os.read(fd, 10) == b""
    except OSError as exc:
        assert exc.errno == 5
    os.close(fd)
    port.plug()
    assert link.exists() and os.path.realpath(link).startswith("/dev/pts/")
    port.close()
    assert first.startswith("/dev/pts/")


@pytest.mark.parametrize("bus", ["can", "serial"])
def test_avis_emulate_runs_until_terminated_and_removes_its_port(tmp_path, bus):
    import signal
    import subprocess
    import sys
    import time

    link = tmp_path / "port"
    proc = subprocess.Popen([sys.executable, "-m", "avis", "emulate", bus, "--link", str(link), "--rate", "1000"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for _ in range(400):
            if link.exists() or proc.poll() is not None:
                break
            time.sleep(0.025)
        assert link.exists() and os.path.realpath(link).startswith("/dev/pts/")
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out
    assert f"avis emulate {bus}" in out and not link.exists()


def test_avis_emulate_names_a_bad_fault():
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "avis", "emulate", "serial", "--link", "/tmp/x", "--fault", "melt:3"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown fault kind 'melt'" in r.stderr
