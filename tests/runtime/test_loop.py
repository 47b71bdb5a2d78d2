"""The control loop in lockstep (SimClock) against test doubles: modes, faults, ramps, overruns, swaps."""
from __future__ import annotations

import numpy as np
import pytest

from avis.runtime.clock import SimClock
from avis.runtime.excitation import ExcitationSpec
from avis.runtime.commands import CommandRejected
from avis.runtime.loop import ControlLoop
from avis.runtime.recorder import Recorder
from avis.runtime.session import join_session, read_session
from avis.drivers.base import DriverOperationError, DriverTimeoutError
from tests.runtime.conftest import GainController, NoiseDriver, fake_bundle, settings

RATE = 2000.0
DT = 1 / RATE


def make_loop(driver=None, bundle=None, **kw):
    driver = driver or NoiseDriver()
    driver.activate()
    bundle = bundle or fake_bundle(factory=lambda n: GainController(n, gain=50.0, offset=1.0))
    return ControlLoop(driver, bundle, settings(**kw), SimClock()), driver


def test_passive_writes_zero_and_ticks_are_on_time():
    loop, drv = make_loop()
    loop.run(max_ticks=200)
    assert loop.tick == 200 and len(drv.writes) == 200
    assert np.all(drv.forces() == 0.0)
    t = loop.stats.summary()
    assert t["overruns"] == 0 and t["lateness_p99_us"] == 0.0
    assert abs(t["period_mean_us"] - 500.0) < 1e-6


def test_timing_status_has_the_same_keys_before_the_first_tick():
    loop, _ = make_loop()
    before = loop.stats.summary()
    loop.run(max_ticks=3)
    after = loop.stats.summary()
    assert before.keys() == after.keys()
    assert before["ticks"] == 0 and before["lateness_p50_us"] is None and before["exec_p99_us"] is None
    assert after["ticks"] == 3 and after["lateness_p50_us"] == 0.0


def test_mode_change_happens_at_a_tick_boundary_and_is_slew_limited():
    loop, drv = make_loop()
    loop.run(max_ticks=10)
    fut = loop.set_mode("loop_shaping")
    assert not fut.done()  # nothing happens between ticks
    loop.run(max_ticks=100)
    assert fut.result()["changed"] and loop.mode == "loop_shaping"
    f = drv.forces()
    assert np.all(f[:10] == 0.0)
    # The double asks for a 1 N offset at once; the slew limit (20000 N/s) spreads it over ticks.
    steps = np.abs(np.diff(f, axis=0)).max()
    assert steps <= 20000.0 * DT + 1e-12
    assert np.allclose(f[-1], 1.0, atol=0.25)
    assert loop.ctrl.initialized_with is not None and np.all(loop.ctrl.initialized_with == 0.0)


def test_unknown_mode_is_rejected_without_changing_anything():
    loop, _ = make_loop()
    fut = loop.set_mode("warp_drive")
    loop.run(max_ticks=1)
    with pytest.raises(CommandRejected, match="unknown mode"):
        fut.result()
    assert loop.mode == "passive"


def _active_loop(hook=None, **kw):
    drv = NoiseDriver(hook=hook)
    loop, drv = make_loop(drv, **kw)
    loop.set_mode("loop_shaping")
    loop.run(max_ticks=100)
    assert loop.mode == "loop_shaping" and np.all(np.abs(drv.forces()[-1]) > 0.5)
    return loop, drv


@pytest.mark.parametrize("kind", ["nan", "frozen", "stuck_seq", "timeout", "out_of_range", "invalid"])
def test_sensor_failure_is_caught_within_5_ticks_and_forces_reach_zero_within_ramp(kind):
    start = 150
    held = {}

    def hook(k, f):
        if k < start:
            return
        if kind == "nan":
            f.accel_m_per_s2[1] = np.nan
        elif kind == "frozen":
            held.setdefault("v", f.accel_m_per_s2[2])
            f.accel_m_per_s2[2] = held["v"]
        elif kind == "stuck_seq":
            f.seq = start
        elif kind == "out_of_range":
            f.accel_m_per_s2[0] = 25.0
        elif kind == "invalid":
            f.valid[3] = False

    loop, drv = _active_loop(hook)
    if kind == "timeout":
        drv.timeouts.update(range(start, start + 1000))
    loop.run(max_ticks=200)
    fault = loop.supervisor.fault
    assert fault is not None, kind
    assert fault.tick - start <= 4, (kind, fault)
    f = drv.forces()
    ramp_ticks = int(np.ceil(0.02 / DT))
    zero_by = fault.tick + ramp_ticks
    assert np.all(f[zero_by:] == 0.0)
    assert np.all(np.abs(f[fault.tick - 1]) > 0.5)  # it was really pushing before
    assert not drv.writes[-1][2]  # amplifiers disabled after the ramp
    assert loop.mode == "passive"
    # latched: no mode change before an explicit reset
    fut = loop.set_mode("loop_shaping")
    loop.run(max_ticks=1)
    with pytest.raises(CommandRejected, match="fault-reset"):
        fut.result()


def test_fault_reset_is_explicit_and_returns_to_passive():
    loop, drv = _active_loop(lambda k, f: f.accel_m_per_s2.__setitem__(0, np.nan) if k == 150 else None)
    loop.run(max_ticks=100)
    assert loop.supervisor.fault.code == "sensor_nonfinite"
    fut = loop.reset_fault()
    loop.run(max_ticks=5)
    assert fut.result()["cleared"]["code"] == "sensor_nonfinite"
    assert loop.supervisor.fault is None and loop.mode == "passive"
    loop.set_mode("loop_shaping")
    loop.run(max_ticks=50)
    assert loop.mode == "loop_shaping"


def test_unstable_controller_is_caught_before_50_ms_of_saturation():
    bundle = fake_bundle(factory=lambda n: GainController(n, gain=0.0, integrate=200.0, offset=0.5))
    drv = NoiseDriver(rms=1e-2)
    loop, drv = make_loop(drv, bundle)
    loop.set_mode("loop_shaping")
    loop.run(max_ticks=4000)
    fault = loop.supervisor.fault
    assert fault is not None and fault.code in ("oscillation", "saturation")
    f = np.abs(drv.forces())
    saturated = np.all(f >= 20.0 - 1e-9, axis=1)
    assert saturated.sum() * DT < 0.05


def test_overrun_skips_missed_slots_and_never_runs_back_to_back():
    clock = SimClock()

    def hook(k, f):
        if k == 50:
            clock.advance(3.2 * DT)  # this tick takes 3.2 periods

    drv = NoiseDriver(hook=hook)
    drv.activate()
    loop = ControlLoop(drv, fake_bundle(), settings(), clock)
    loop.run(max_ticks=100)
    s = loop.stats.summary()
    assert s["overruns"] == 1 and s["skipped_slots"] == 3
    assert loop.slot == loop.tick + 3
    # tick 50 ran until slot 53.2: slots 51..53 are dropped, tick 51 waits for slot 54 (not at
    # once), so the last tick (99) runs at slot 102.
    assert abs(clock.now() - 102 * DT) < 1e-9


def test_sustained_lost_slots_latch_a_timing_fault_with_the_figures():
    """Every tick from 100 on takes 2.5 periods (a CPU hog): 67 % of the slots are lost, above
    the 60 % limit, so the watchdog latches `timing` and the forces ramp to zero."""
    clock = SimClock()

    def hook(k, f):
        if k >= 100:
            clock.advance(2.5 * DT)

    drv = NoiseDriver(hook=hook)
    drv.activate()
    loop = ControlLoop(drv, fake_bundle(factory=lambda n: GainController(n, gain=50.0, offset=1.0)), settings(),
                       clock)
    loop.set_mode("loop_shaping")
    loop.run(max_ticks=4000)
    fault = loop.supervisor.fault
    assert fault is not None and fault.code == "timing", fault
    assert "slots skipped" in fault.message and "overruns" in fault.message
    # the 5 s window (10000 slots) needs 6000 lost ones: 3000 slow ticks, each losing two
    assert 3000 <= fault.tick <= 3200
    assert loop.mode == "passive" and np.all(drv.forces()[-1] == 0.0)
    assert loop.last_ramp is not None and loop.last_ramp["took_s"] <= loop.last_ramp["limit_s"] + 3 * DT
    kinds = [e["kind"] for e in loop.events]
    assert "fault" in kinds and "forces-zero" in kinds


class DeadLinkDriver(NoiseDriver):
    """From tick ``dies_at`` the link is down: every read waits 50 ms (clock time) for a
    reconnect attempt and fails."""

    def __init__(self, clock, dies_at):
        super().__init__()
        self.clock, self.dies_at, self.reads_after_death = clock, dies_at, 0

    def _read(self):
        if self.k >= self.dies_at:
            self.reads_after_death += 1
            self.k += 1
            self.clock.advance(0.05)
            raise DriverOperationError("link down (test)")
        return super()._read()


def test_a_dead_link_does_not_slow_the_ramp_forces_are_zero_within_the_ramp_time():
    clock = SimClock()
    drv = DeadLinkDriver(clock, dies_at=400)
    drv.activate()
    loop = ControlLoop(drv, fake_bundle(factory=lambda n: GainController(n, gain=50.0, offset=1.0)), settings(),
                       clock)
    loop.set_mode("loop_shaping")
    loop.run(max_ticks=500)
    fault = loop.supervisor.fault
    assert fault is not None and fault.code == "frame_stale"
    assert np.all(drv.forces()[-1] == 0.0)
    # 3 stale reads to detect (each waited 50 ms), then the ramp does not read at all
    ramp = loop.last_ramp
    assert ramp is not None and ramp["took_s"] <= 0.02 + 2 * DT, ramp
    assert drv.reads_after_death <= 3 + (500 - ramp["tick"])


def test_a_late_link_is_still_read_and_the_ramp_ends_within_one_timeout():
    """Read timeouts (the link is up, the answer late): the loop keeps reading, so samples stay
    paired with ticks; the ramp, in seconds, is over at the first tick after its time."""
    clock = SimClock()

    class Late(NoiseDriver):
        def _read(self):
            if self.k >= 400:
                self.k += 1
                clock.advance(0.05)
                raise DriverTimeoutError("late (test)")
            return super()._read()

    drv = Late()
    drv.activate()
    loop = ControlLoop(drv, fake_bundle(factory=lambda n: GainController(n, gain=50.0, offset=1.0)), settings(),
                       clock)
    loop.set_mode("loop_shaping")
    loop.run(max_ticks=420)
    assert loop.supervisor.fault.code == "frame_stale"
    assert drv.k == 420  # every tick read
    assert loop.last_ramp["took_s"] <= 0.02 + 0.05 + DT and np.all(drv.forces()[-1] == 0.0)


def test_stop_during_a_fault_ramp_keeps_its_end():
    loop, drv = make_loop()
    loop.set_mode("loop_shaping")
    loop.run(max_ticks=200)
    loop.supervisor.trip("saturation", "test", loop.tick, loop.tick * DT)
    loop.run(max_ticks=10)  # 10 of the 40 ramp ticks
    loop.request_stop("test stop")
    loop.run(max_ticks=100)
    assert not loop.running and loop.last_ramp["took_s"] <= 0.02 + DT
    assert np.all(drv.forces()[-1] == 0.0)


def test_a_short_stall_is_counted_but_is_no_timing_fault():
    clock = SimClock()

    def hook(k, f):
        if k == 100:
            clock.advance(200 * DT)  # 0.1 s lost once: 2 % of the 5 s window

    drv = NoiseDriver(hook=hook)
    drv.activate()
    loop = ControlLoop(drv, fake_bundle(), settings(), clock)
    loop.run(max_ticks=3000)
    assert loop.supervisor.fault is None and loop.stats.skipped_slots == 200


def test_payload_swap_while_active_is_bumpless():
    loop, drv = _active_loop()
    new = fake_bundle("config/heavy_instrument.yaml", factory=lambda n: GainController(n, gain=50.0, offset=-2.0))
    before = drv.forces()[-1].copy()
    fut = loop.install(new)
    loop.run(max_ticks=400)
    assert fut.result()["payload"] == "heavy_instrument"
    assert np.allclose(loop.ctrl.initialized_with, before, atol=0.2)
    f = drv.forces()
    assert np.abs(np.diff(f, axis=0)).max() <= 20000.0 * DT + 1e-12
    assert loop.limiter.force_limit_N == 25.0


def test_payload_swap_without_the_running_mode_changes_nothing():
    loop, drv = _active_loop()
    broken = fake_bundle("config/heavy_instrument.yaml", fail=("loop_shaping",))
    fut = loop.install(broken)
    loop.run(max_ticks=5)
    with pytest.raises(CommandRejected, match="not available"):
        fut.result()
    assert loop.bundle.name == "default" and loop.mode == "loop_shaping"


def test_open_loop_excitation_is_the_force_and_is_recorded(tmp_path):
    loop, drv = make_loop()
    rec = Recorder(tmp_path, RATE, True, {}, prefix="exc")
    loop.attach_recorder(rec)
    spec = ExcitationSpec(kind="multisine", channels=(1, 3), level_N=0.5, f_lo_hz=5, f_hi_hz=100, period_s=1.0,
                          identify=False)
    loop.start_excitation(spec)
    loop.run(max_ticks=2000)
    loop.attach_recorder(None)
    loop.run(max_ticks=1)
    rec.close()
    f = drv.forces()
    assert np.all(f[:, [1, 3]] == 0.0)
    assert 0.3 < f[200:, 0].std() < 0.6
    segs = read_session(tmp_path)
    assert segs[-1].meta["excitation"] == ["u1", "u3"] and segs[-1].meta["mode"] == "open_loop"
    t, cols = join_session(segs)
    assert np.allclose(cols["u1"], cols["e1"]) and np.allclose(cols["u1"], f[: len(t), 0], atol=1e-8)


def test_stop_ramps_to_zero_then_returns():
    loop, drv = _active_loop()
    loop.request_stop("test")
    loop.run(max_ticks=1000)
    assert not loop.running and loop.stopped.is_set()
    f = drv.forces()
    assert loop.tick < 100 + 60
    assert np.all(f[-1] == 0.0) and not drv.writes[-1][2]
    assert np.abs(np.diff(f, axis=0)).max() <= 20000.0 * DT + 1e-12


def test_sensor_fallback_keeps_the_table_active(tmp_path):
    import yaml
    text = open("config/default.yaml").read() + "\nsupervisor:\n  sensor_fallback: true\n"
    p = tmp_path / "fb.yaml"
    p.write_text(text)
    loop, drv = make_loop(NoiseDriver(hook=lambda k, f: f.accel_m_per_s2.__setitem__(2, np.nan) if k >= 150 else None),
                          fake_bundle(p, factory=lambda n: GainController(n, gain=50.0, offset=1.0)))
    loop.set_mode("loop_shaping")
    loop.run(max_ticks=300)
    assert loop.supervisor.fault is None and loop.mode == "loop_shaping"
    assert list(loop.ctrl.sensor_mask) == [True, True, False, True]
    assert loop.supervisor.ignored[2]
    assert np.all(np.isfinite(drv.forces())) and np.all(np.abs(drv.forces()[-1]) > 0.5)
    assert any(e["kind"] == "sensor-lost" for e in loop.events)


def test_an_unexpected_exception_sets_zero_forces_disables_and_says_why():
    class Broken(NoiseDriver):
        def _read(self):
            if self.k == 120:
                raise RuntimeError("driver bug")
            return super()._read()

    drv = Broken()
    loop, drv = make_loop(drv)
    loop.set_mode("loop_shaping")
    with pytest.raises(RuntimeError, match="driver bug"):
        loop.run(max_ticks=500)
    assert "loop crashed: RuntimeError: driver bug" in loop.exit_reason
    seq, force, enable = drv.writes[-1]
    assert np.all(force == 0.0) and enable is False and not loop.running


def test_status_is_json_serialisable_and_complete():
    import json
    from avis.runtime.service.protocol import encode
    loop, _ = _active_loop()
    st = json.loads(encode({"ok": True, "status": loop.status()}))["status"]
    assert st["mode"] == "loop_shaping" and st["payload"]["payload"] == "default"
    assert set(st["payload"]["modes"]) == {"passive", "loop_shaping", "pole_placement", "lqg", "hinf",
                                           "loop_shaping+ff", "pole_placement+ff", "lqg+ff", "hinf+ff"}
    assert st["timing"]["ticks"] == 100 and st["fault"] is None


class _SpinClock(SimClock):
    spin_s = 2e-4


@pytest.mark.parametrize("scheduler, rate_hz, expected_spin_s", [
    ("SCHED_FIFO prio 80", 10000.0, 0.4e-4),  # 200 us spin > 100 us period: capped at 40 %
    ("SCHED_FIFO prio 80", 2000.0, 2e-4),  # 200 us of 500 us is already inside the budget
    ("SCHED_OTHER", 10000.0, 2e-4),  # not real-time: no budget to protect, sleeps are coarse
])
def test_spin_is_capped_under_fifo_so_the_rt_budget_never_throttles(scheduler, rate_hz, expected_spin_s):
    drv = NoiseDriver()
    drv.activate()
    loop = ControlLoop(drv, fake_bundle(rate_hz=rate_hz), settings(rate_hz=rate_hz), _SpinClock())
    loop.realtime = {"scheduler": scheduler}
    loop._cap_spin_under_fifo()
    assert loop.clock.spin_s == pytest.approx(expected_spin_s)
    assert ("spin_capped" in loop.realtime) == (expected_spin_s < 2e-4)


def test_the_driver_state_is_true_to_its_link():
    """A link driver whose link is down (or whose last read timed out) is not reported "active"."""
    from types import SimpleNamespace

    from avis.drivers.base import DriverState, LinkFault
    from avis.runtime.loop_status import driver_status

    def drv(up: bool, faults: LinkFault, state=DriverState.ACTIVE):
        return SimpleNamespace(name="serial", state=state, last_faults=faults,
                               link_status=lambda: {"up": up, "last_faults": str(faults)})

    assert driver_status(drv(True, LinkFault.NONE))["state"] == "active"
    assert driver_status(drv(False, LinkFault.NONE))["state"] == "link_down"
    assert driver_status(drv(True, LinkFault.TIMEOUT | LinkFault.MISSING))["state"] == "link_down"
    assert driver_status(drv(True, LinkFault.CORRUPT))["state"] == "active"  # a bad frame is not a dead link
    assert driver_status(drv(False, LinkFault.NONE, DriverState.INACTIVE))["state"] == "inactive"
    sim = SimpleNamespace(name="sim", state=DriverState.ACTIVE)
    assert driver_status(sim) == {"name": "sim", "state": "active"}


def test_an_excitation_over_the_force_limit_is_refused_with_the_level_that_fits():
    """Issue 29: 300 N rms against a 20 N limit used to be accepted and latch a saturation
    fault at once. The peak of the very signal that would play is compared with the limit."""
    loop, drv = make_loop()
    limit = loop.limiter.force_limit_N
    spec = ExcitationSpec(kind="multisine", channels=(1, 2, 3, 4), level_N=limit, f_lo_hz=5, f_hi_hz=100,
                          period_s=1.0, identify=False)
    fut = loop.start_excitation(spec)
    loop.run(max_ticks=2)
    with pytest.raises(CommandRejected, match="exceeds the payload's force limit") as exc:
        fut.result(1)
    fits = float(str(exc.value).split("level_N below ")[1].split(" N")[0])
    assert 0.2 * limit < fits < limit  # a multisine's crest factor is above 1
    assert loop.excitation is None and loop.supervisor.fault is None
    ok = loop.start_excitation(ExcitationSpec(kind="multisine", channels=(1, 2, 3, 4), level_N=0.95 * fits,
                                              f_lo_hz=5, f_hi_hz=100, period_s=1.0, identify=False))
    loop.run(max_ticks=1500)
    assert ok.result(1)["excitation"]["level_N"] == pytest.approx(0.95 * fits)
    assert loop.supervisor.fault is None and np.abs(drv.forces()).max() <= limit
    forced = loop.start_excitation(ExcitationSpec(kind="random", channels=(1, 2, 3, 4), level_N=300.0,
                                                  identify=False, saturate=True))
    loop.run(max_ticks=200)
    assert forced.result(1)["excitation"]["saturate"] is True  # a deliberate fault injection plays
