"""The real loop, supervisor, recorder and controllers against the simulated plant, in lockstep.

Everything is judged from the recording the runtime wrote (the interchange format, read back
with the strict reader), as an engineer at the table would.
"""
from __future__ import annotations

import numpy as np
import pytest

from avis.config import load_payload
from avis.tools.identification.transmissibility import isolation_at_resonance, measure_transmissibility, select_segments
from avis.runtime.bundle import default_designer, prepare_bundle
from avis.runtime.session import join_session, read_session

from conftest import CONFIG, lockstep, max_step

pytestmark = pytest.mark.hil
RATE = 2000.0
DT = 1 / RATE


@pytest.mark.parametrize("mode", ["loop_shaping", "lqg"])
def test_active_isolation_lowers_transmissibility_at_the_mount_resonance_by_15_db(tmp_path, mode):
    loop, _ = lockstep(tmp_path)
    loop.run_for(12.0)
    loop.set_mode(mode)
    loop.run_for(12.0)
    loop.recorder.close()
    segs = read_session(tmp_path)
    passive = measure_transmissibility(select_segments(segs, lambda m: m["runtime_mode"] == "passive"), "passive")
    active = measure_transmissibility(select_segments(segs, lambda m: m["runtime_mode"] == mode), mode)
    iso = isolation_at_resonance(passive, active)
    # the passive peak is the heave mount resonance (seed-notes item 4: 9.13 Hz undamped)
    assert 8.0 < iso["resonance_hz"] < 10.5
    assert iso["passive_db"] > 12.0
    assert iso["reduction_db"] >= 15.0, iso
    # and the active loop does not amplify the floor anywhere in the isolation band
    band = (active.freqs_hz > 1.0) & (active.freqs_hz < 100.0)
    assert np.max(20 * np.log10(np.abs(active.T[band]))) < 6.0


def test_payload_swap_while_active_has_no_force_step_beyond_the_slew_limit(tmp_path):
    loop, _ = lockstep(tmp_path)
    loop.set_mode("loop_shaping")
    loop.run_for(3.0)
    heavy = load_payload(CONFIG / "heavy_instrument.yaml")
    bundle = prepare_bundle(heavy, RATE)  # designed and checked here, off the loop
    fut = loop.install(bundle)
    swap_tick = loop.tick
    loop.run_for(3.0)
    assert fut.result()["payload"] == "heavy_instrument"
    loop.recorder.close()
    segs = read_session(tmp_path)
    assert [s.meta["payload"] for s in segs][-1] == "heavy_instrument"
    t, cols = join_session(segs)
    u = np.column_stack([cols[f"u{i}"] for i in range(1, 5)])
    slew = load_payload().section("actuators")["slew_limit_N_per_s"]
    assert max_step(u) <= slew * DT * (1 + 1e-9)
    # bumpless: the swap itself adds no transient to the force (compare with the second before)
    before = np.abs(u[swap_tick - 2000:swap_tick]).max()
    after = np.abs(u[swap_tick:swap_tick + 400]).max()
    assert after <= 3.0 * before + 0.05
    jumps = np.abs(np.diff(u, axis=0)).max(axis=1)
    # the switch itself is exact, and the new controller starts on the trajectory that keeps
    # the force (StepController.initialize): its next steps change the force no more than the
    # running loop did from tick to tick in the second before (measured: at most 0.42 mN after,
    # median 0.44 mN / max 1.4 mN before; a minimum-norm start state made 4-6 mN)
    assert jumps[swap_tick - 1] <= 5 * np.median(jumps[swap_tick - 2000:swap_tick]) + 1e-3
    assert jumps[swap_tick:swap_tick + 20].max() <= jumps[swap_tick - 2000:swap_tick].max()


@pytest.mark.parametrize("kind", ["nan", "freeze", "stale", "dropout"])
def test_sensor_failure_detected_within_5_ticks_and_forces_zero_within_ramp(tmp_path, kind):
    loop, drv = lockstep(tmp_path)
    loop.set_mode("loop_shaping")
    loop.run_for(2.0)
    fail_tick = loop.tick + 100
    drv.inject_fault(kind, channel=3, at_s=fail_tick * DT)
    loop.run_for(0.5)
    fault = loop.supervisor.fault
    assert fault is not None
    assert fault.tick - fail_tick <= 5, fault
    loop.recorder.close()
    t, cols = join_session(read_session(tmp_path))
    u = np.column_stack([cols[f"u{i}"] for i in range(1, 5)])
    flag = cols["fault"]
    first = int(np.flatnonzero(flag)[0])
    assert first == fault.tick
    ramp = load_payload().section("supervisor")["ramp_time_s"]
    zero_from = first + int(np.ceil(ramp * RATE))
    assert np.all(u[zero_from:] == 0.0)
    assert np.abs(u[first - 50:first]).max() > 1e-3  # it was actively pushing before
    assert (t[zero_from] - t[first]) <= ramp + 1e-9


class _Flipped:
    """A real design with its sign flipped and its gain raised: positive feedback, unstable."""

    def __init__(self, inner, gain: float) -> None:
        self.inner, self.gain = inner, gain
        self.name, self.rate_hz, self.sensor_mask = inner.name, inner.rate_hz, inner.sensor_mask
        self._out = np.zeros(4)
        self._back = np.zeros(4)

    def step(self, y):
        np.multiply(self.inner.step(y), self.gain, out=self._out)
        return self._out

    def reset(self):
        self.inner.reset()

    def initialize(self, force_N, accel_m_per_s2=None, offset_m_per_s2=None):
        self.inner.initialize(force_N / self.gain, accel_m_per_s2, offset_m_per_s2)

    def applied(self, force_N):
        np.divide(force_N, self.gain, out=self._back)
        self.inner.applied(self._back)

    def activate(self, force_N, accel_m_per_s2=None, offset_m_per_s2=None):
        self.reset()
        self.initialize(force_N, accel_m_per_s2, offset_m_per_s2)

    def deactivate(self):
        self.inner.deactivate()


def test_unstable_controller_is_caught_before_the_actuators_saturate_for_50_ms(tmp_path):
    def designer(cfg, rate_hz, mask):
        designs = default_designer(cfg, rate_hz, mask)

        class Unstable:
            report = designs.report

            @staticmethod
            def make(name):
                return _Flipped(designs.make(name), -8.0)

        return Unstable()

    loop, _ = lockstep(tmp_path, designer=designer)
    loop.run_for(1.0)
    loop.set_mode("loop_shaping")
    loop.run_for(3.0)
    fault = loop.supervisor.fault
    assert fault is not None and fault.code in ("oscillation", "saturation"), fault
    loop.recorder.close()
    t, cols = join_session(read_session(tmp_path))
    u = np.column_stack([cols[f"u{i}"] for i in range(1, 5)])
    limit = load_payload().section("actuators")["force_limit_N"]
    saturated = np.abs(u).max(axis=1) >= limit * (1 - 1e-9)
    # longest run of consecutive saturated ticks
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], saturated.astype(int), [0]]))))[::2]
    longest_s = (runs.max() if runs.size else 0) * DT
    assert longest_s < 0.05, longest_s
    assert np.all(u[-100:] == 0.0)


def test_excitation_on_top_of_the_controller_is_recorded_and_identifies_the_plant(tmp_path):
    from avis.plant import force_response
    from avis.tools.identification.frf import estimate_frf

    loop, _ = lockstep(tmp_path)
    loop.set_mode("loop_shaping")
    loop.run_for(0.5)
    from avis.runtime.excitation import ExcitationSpec

    # independent random on all four (a zippered multisine excites one actuator per line, so the
    # MIMO H1 needs the random kind)
    loop.start_excitation(ExcitationSpec(kind="random", channels=(1, 2, 3, 4), level_N=1.0, f_lo_hz=5.0,
                                         f_hi_hz=150.0, period_s=16.0, seed=4))
    loop.run_for(8.0)
    loop.recorder.close()
    segs = read_session(tmp_path)
    seg = [s for s in segs if s.meta["excitation"]][-1]
    assert seg.meta["mode"] == "closed_loop" and seg.meta["excitation"] == ["e1", "e2", "e3", "e4"]
    keep = seg.t >= 0.5
    u, y, e = (seg.signals(p)[keep] for p in ("u", "y", "e"))
    assert np.abs(u - e).max() > 0.01  # the controller really acts on top of the excitation
    # closed-loop identification with the injected excitation as reference: the plant's G_sys
    est = estimate_frf(u, y, RATE, references=e, nperseg=2000)
    model = force_response(load_payload().table, est.freqs_hz, "actuator_accel")
    sel = (est.freqs_hz >= 20) & (est.freqs_hz <= 100)
    ratio_db = 20 * np.log10(np.abs(est.H[sel, 0, 0]) / np.abs(model[sel, 0, 0]))
    assert np.median(np.abs(ratio_db)) < 1.5, ratio_db


def test_each_mode_runs_the_design_of_its_name(tmp_path):
    loop, _ = lockstep(tmp_path, record=False)
    for mode in ("pole_placement", "lqg", "loop_shaping"):
        loop.set_mode(mode)
        loop.run_for(1.5)
        assert loop.mode == mode and loop.supervisor.fault is None
        assert loop.ctrl.name == mode


def test_with_fallback_enabled_a_lost_sensor_keeps_the_table_isolated(tmp_path):
    cfg = tmp_path / "fallback.yaml"
    cfg.write_text((CONFIG / "default.yaml").read_text() + "\nsupervisor:\n  sensor_fallback: true\n")
    loop, drv = lockstep(tmp_path / "rec", config=cfg)
    loop.run_for(8.0)
    loop.set_mode("loop_shaping")
    loop.run_for(1.0)
    drv.inject_fault("nan", channel=2, at_s=loop.tick * DT + 0.01)
    loop.run_for(9.0)
    assert loop.supervisor.fault is None and loop.mode == "loop_shaping"
    assert list(loop.ctrl.sensor_mask) == [True, False, True, True]
    loop.recorder.close()
    segs = read_session(tmp_path / "rec")
    lost = [s for s in segs if "sensor 2 lost" in s.meta["notes"]]
    assert lost, [s.meta["notes"] for s in segs]
    passive = measure_transmissibility(select_segments(segs, lambda m: m["runtime_mode"] == "passive"), "passive")
    three = measure_transmissibility(lost, "three sensors")
    iso = isolation_at_resonance(passive, three)
    assert iso["reduction_db"] >= 10.0, iso  # still isolating on three sensors


@pytest.mark.parametrize("mode", ["loop_shaping", "lqg"])
def test_strong_floor_motion_does_not_trip_the_oscillation_detector(tmp_path, mode):
    """0.2 m/s^2 rms of floor motion (five times the other tests'): the force builds up as the
    floor starts and bursts with it; the envelope once tripped the detector 0.8 s in."""
    from avis.drivers.sim.settings import FloorSettings, SimSettings

    cfg = load_payload(None)
    sim = SimSettings.from_config(cfg).with_(floor=FloorSettings(kind="random", level_m_per_s2_rms=0.2))
    loop, _ = lockstep(tmp_path, sim_settings=sim, record=False)
    loop.set_mode(mode)
    loop.run_for(20.0)
    assert loop.supervisor.fault is None, loop.supervisor.fault
    assert loop.limiter.saturated_ticks == 0
