"""Per-tick cost of the serial driver on a pseudo-terminal: encode + write the COMMAND, read +
resynchronise + check + decode the SENSOR frame (run with --benchmark-enable)."""
from __future__ import annotations

import os

import numpy as np

from avis.drivers.base import ActuatorCommand, LinkFault
from avis.drivers.emulators.pty import PtyPort
from avis.drivers.serial import SerialDriver
from avis.drivers.serial import protocol as p


def test_serial_driver_tick(benchmark, tmp_path):
    port = PtyPort(tmp_path / "daq")
    drv = SerialDriver(rate_hz=2000, settings={"port": str(tmp_path / "daq")})
    drv.activate()
    frames = [p.encode_sensor(n, [0.001, 0.002, 0.003, 0.004], [-0.001] * 4) for n in range(1 << 12)]
    cmd = ActuatorCommand(np.array([0.1, -0.2, 0.3, -0.4]))
    state = {"n": 0}

    def setup():
        port.read(0.0)  # the board takes the command bytes (not timed)
        port.write(frames[state["n"] % len(frames)])
        state["n"] += 1

    def one_tick():
        frame = drv.read()
        drv.write(cmd)
        return frame

    frame = benchmark.pedantic(one_tick, setup=setup, rounds=3000, iterations=1, warmup_rounds=50)
    assert frame.link_faults == LinkFault.NONE
    np.testing.assert_allclose(frame.accel_m_per_s2, [0.001, 0.002, 0.003, 0.004], atol=2e-6)
    drv.close()
    port.close()
    assert not os.path.exists(tmp_path / "daq")
