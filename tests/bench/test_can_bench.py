"""Per-tick cost of the CAN driver on python-can's virtual bus: encode + send the command set,
receive + check + decode the sample (target <= 30 us per tick; run with --benchmark-enable)."""
from __future__ import annotations

import can
import numpy as np
import pytest

from avis.drivers.base import ActuatorCommand, LinkFault
from avis.drivers.can import CanDriver, load_layout


@pytest.mark.parametrize("layout", ["classic", "fd"])
def test_can_driver_tick(benchmark, layout):
    lay = load_layout(layout, True)
    drv = CanDriver(rate_hz=2000, settings={"interface": "virtual", "channel": f"bench-{layout}", "layout": layout})
    peer = can.Bus(interface="virtual", channel=f"bench-{layout}")
    # The sensor node's frames for every counter value, encoded once (the node is not timed).
    samples = []
    for counter in range(16):
        msgs = []
        for spec in lay.sensors:
            v = {"Counter": counter, **{n: 0 for n, _, _ in spec.flags}}
            v.update({n: 0.001 * (ch + 1) * (1 if kind == "accel" else -1) for n, ch, kind in spec.channels})
            m = spec.can_message()
            m.data = spec.encode(v)
            msgs.append(m)
        samples.append(msgs)
    drv.activate()
    cmd = ActuatorCommand(np.array([0.1, -0.2, 0.3, -0.4]))
    state = {"n": 0}

    def setup():
        while peer.recv(0.0) is not None:  # the node takes the commands
            pass
        for m in samples[state["n"] % 16]:
            peer.send(m)
        state["n"] += 1

    def one_tick():
        frame = drv.read()
        drv.write(cmd)
        return frame

    frame = benchmark.pedantic(one_tick, setup=setup, rounds=3000, iterations=1, warmup_rounds=50)
    assert frame.link_faults == LinkFault.NONE
    np.testing.assert_allclose(frame.accel_m_per_s2, [0.001, 0.002, 0.003, 0.004], atol=2e-6)
    drv.close()
    peer.shutdown()


def test_can_codec_tick(benchmark):
    """The driver's own share of a classic tick, without the bus: encode + seal two command
    frames, check + decode four sensor frames (python-can's virtual bus adds its deepcopy and
    queue per frame on top)."""
    lay = load_layout("classic", True)
    sensor = []
    for spec in lay.sensors:
        v = {"Counter": 5, **{n: 0 for n, _, _ in spec.flags}, **{n: 0.001 for n, _, _ in spec.channels}}
        sensor.append((spec, bytes(spec.encode(v))))
    cmds = [(spec, {"Counter": 5, "Enable": 1, **{n: 0.1 for n, _, _ in spec.channels}}) for spec in lay.commands]

    def codec():
        out = [spec.encode(values) for spec, values in cmds]
        got = [spec.decode(data) for spec, data in sensor]
        return out, got

    out, got = benchmark(codec)
    assert all(g["Counter"] == 5 for g in got) and len(out) == 2
