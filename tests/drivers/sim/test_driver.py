"""The sim driver: contract, lockstep timing, ZOH force latch, faults, and its tick cost."""
from __future__ import annotations

import numpy as np
import pytest

from avis.config import load_payload
from avis.drivers import (
    ActuatorCommand, DriverInitializationError, DriverOperationError, DriverState, DriverStateError, driver_class,
)
from avis.drivers.sim import FloorSettings, SimSettings, SimulatedPlant, TimeDelay
from avis.drivers.sim.driver import SimDriver

CFG = load_payload()
QUIET = SimSettings(floor=FloorSettings(kind="none"), noise_m_per_s2_rms=0.0, quantize=False)


def test_registered_by_name_with_floor_sensors():
    cls = driver_class("sim")
    assert cls is SimDriver
    d = cls(CFG, rate_hz=1000.0)
    assert d.has_base_sensors and d.name == "sim"
    d.close()


def test_lifecycle_is_idempotent_and_enforced():
    d = SimDriver(CFG)
    with pytest.raises(DriverStateError):
        d.read()
    d.configure()
    d.configure()
    assert d.state is DriverState.INACTIVE
    with pytest.raises(DriverStateError):
        d.write(ActuatorCommand())
    with d:
        assert d.state is DriverState.ACTIVE
        d.activate()
        d.read()
    assert d.state is DriverState.CLOSED
    d.close()
    with pytest.raises(DriverStateError):
        d.configure()


def test_bad_settings_are_an_initialization_error():
    from avis.drivers.sim import PlateFlex
    d = SimDriver(CFG, settings=QUIET.with_effects(PlateFlex(2.0, 0.01)))
    with pytest.raises(DriverInitializationError, match="plate_flex"):
        d.activate()


def test_simulated_clock_and_sequence():
    with SimDriver(CFG, rate_hz=2000.0, settings=QUIET) as d:
        frames = []
        for _ in range(5):
            f = d.read()
            frames.append((f.seq, f.t_s))
            d.write(ActuatorCommand(np.zeros(4), seq=f.seq))
    assert frames == [(i, i / 2000.0) for i in range(5)]


def test_read_write_equals_plant_steps_with_zoh():
    """write() after read n acts over [t_n, t_n+1); without a write the force is held."""
    u = np.random.default_rng(0).standard_normal((50, 4))
    plant = SimulatedPlant(CFG, 2000.0, QUIET)
    expected, _ = plant.run(np.repeat(u[::2], 2, axis=0))  # each force held for two samples
    got = []
    with SimDriver(CFG, 2000.0, QUIET) as d:
        for n in range(50):
            got.append(d.read().accel_m_per_s2.copy())
            if n % 2 == 0:
                d.write(ActuatorCommand(u[n]))
    np.testing.assert_array_equal(np.array(got), expected)
    assert np.abs(expected[1]).max() > 0  # the first force shows in the next reading, not before
    assert np.abs(expected[0]).max() == 0


def test_disable_and_non_finite_commands_give_zero_force():
    with SimDriver(CFG, 2000.0, QUIET) as d:
        d.read()
        d.write(ActuatorCommand(np.full(4, 5.0), enable=False))
        assert np.abs(d.read().accel_m_per_s2).max() == 0
        d.write(ActuatorCommand(np.full(4, 5.0)))
        assert np.abs(d.read().accel_m_per_s2).max() > 0
        with pytest.raises(DriverOperationError, match="non-finite"):
            d.write(ActuatorCommand(np.array([1.0, np.nan, 0.0, 0.0])))
        np.testing.assert_array_equal(d._force, 0.0)
        with pytest.raises(DriverOperationError, match="4 values"):
            d.write(ActuatorCommand(np.ones(3)))
        for _ in range(3):
            assert np.isfinite(d.read().accel_m_per_s2).all()


@pytest.mark.parametrize("kind", ["nan", "freeze", "dropout", "stale"])
def test_injected_sensor_faults(kind):
    st = SimSettings(floor=FloorSettings(kind="random", level_m_per_s2_rms=0.05))
    with SimDriver(CFG, 2000.0, st, seed=2) as d:
        for _ in range(10):
            d.read()
        d.inject_fault(kind, channel=3)
        seq_before = d.read().seq if kind == "stale" else None
        frames = [d.read().copy() for _ in range(5)]
    ch = [f.accel_m_per_s2[2] for f in frames]
    if kind == "nan":
        assert np.isnan(ch).all() and np.isfinite([f.accel_m_per_s2[1] for f in frames]).all()
    elif kind == "freeze":
        assert len(set(ch)) == 1 and len({f.accel_m_per_s2[1] for f in frames}) == 5
    elif kind == "dropout":
        assert not any(f.valid[2] for f in frames) and all(f.valid[1] for f in frames)
    else:
        assert {f.seq for f in frames} == {seq_before}


def test_fault_from_config_starts_at_its_time():
    from avis.drivers.sim import SensorFault
    st = QUIET.with_(faults=(SensorFault("nan", 1, 0.002),))
    with SimDriver(CFG, 2000.0, st) as d:
        vals = [d.read().accel_m_per_s2[0] for _ in range(8)]
    assert not np.isnan(vals[:4]).any() and np.isnan(vals[4:]).all()


def test_delay_is_seen_through_the_driver():
    with SimDriver(CFG, 2000.0, QUIET.with_effects(TimeDelay(0.002))) as d:
        d.read()
        d.write(ActuatorCommand(np.full(4, 3.0)))
        first = [np.abs(d.read().accel_m_per_s2).max() for _ in range(6)]
    assert first[:4] == [0.0] * 4 and first[4] > 0  # 2 ms = 4 samples at 2 kHz


def test_tick_benchmark(benchmark):
    """One read() + write() with the linear plant, floor and noise (target <= ~10 us median)."""
    d = SimDriver(CFG, 2000.0, SimSettings(), seed=1)
    d.activate()
    cmd = ActuatorCommand(np.zeros(4))

    def tick():
        d.read()
        d.write(cmd)

    benchmark(tick)
    d.close()


def test_nonlinear_step_benchmark(benchmark):
    """One plant step with cubic springs and dry friction (2 sub-steps): the cost of the
    nonlinear physics, reported, not asserted."""
    from avis.drivers.sim import CoulombFriction, CubicStiffness
    p = SimulatedPlant(CFG, 2000.0, SimSettings(effects=(CubicStiffness(1e10), CoulombFriction(0.05))), seed=1)
    f = np.full(4, 0.5)
    benchmark(p.step, f)
    assert np.isfinite(p.accel_m_per_s2).all()
