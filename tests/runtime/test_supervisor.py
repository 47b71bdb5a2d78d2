"""The supervisor's checks: sequence, link, rigid-body consistency, instability, latching."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.drivers.base import LinkFault, SensorFrame
from avis.plant import actuator_points_m, point_map
from avis.runtime.settings import SupervisorSettings
from avis.runtime.supervisor import FRAME_FAULT, FRAME_OK, FRAME_STALE, Supervisor

DT = 5e-4
PTS = actuator_points_m(0.348, 0.300, 0.055)
T = point_map(PTS)  # rigid-body motion q -> readings


def frames(values, seqs=None):
    for k, v in enumerate(values):
        yield SensorFrame(t_s=k * DT, seq=k if seqs is None else seqs[k], accel_m_per_s2=np.asarray(v, float))


def run(sup, values, seqs=None):
    for k, f in enumerate(frames(values, seqs)):
        r = sup.check_frame(f, k, k * DT)
        if r == FRAME_FAULT:
            return k
    return None


def test_sequence_backwards_and_large_gaps_trip_small_gaps_do_not():
    rng = np.random.default_rng(0)
    vals = 1e-3 * rng.standard_normal((10, 4))
    assert run(Supervisor(SupervisorSettings(), DT, PTS), vals, [0, 1, 2, 4, 5, 6, 7, 8, 9, 10]) is None
    sup = Supervisor(SupervisorSettings(), DT, PTS)
    assert run(sup, vals, [0, 1, 2, 6, 7, 8, 9, 10, 11, 12]) == 3 and sup.fault.code == "sequence"
    sup = Supervisor(SupervisorSettings(), DT, PTS)
    assert run(sup, vals, [0, 1, 2, 1, 7, 8, 9, 10, 11, 12]) == 3 and "backwards" in sup.fault.message


def test_link_faults_corrupt_trips_missing_holds():
    sup = Supervisor(SupervisorSettings(), DT, PTS)
    f = SensorFrame(seq=0, accel_m_per_s2=np.full(4, 1e-3))
    assert sup.check_frame(f, 0, 0.0) == FRAME_OK
    f2 = SensorFrame(seq=1, accel_m_per_s2=np.full(4, 2e-3), link_faults=LinkFault.MISSING)
    assert sup.check_frame(f2, 1, DT) == FRAME_STALE
    f3 = SensorFrame(seq=2, accel_m_per_s2=np.full(4, 3e-3), link_faults=LinkFault.CORRUPT)
    assert sup.check_frame(f3, 2, 2 * DT) == FRAME_FAULT and sup.fault.code == "link"


def test_large_rigid_motion_is_fine_but_one_wrong_sensor_is_inconsistent():
    t = np.arange(2000) * DT
    q = np.column_stack([2.0 * np.sin(2 * np.pi * 9 * t), 5.0 * np.sin(2 * np.pi * 11 * t), 4.0 * np.cos(2 * np.pi * 12 * t)])
    rigid = q @ T.T
    assert np.abs(rigid).max() < 19.0
    assert run(Supervisor(SupervisorSettings(), DT, PTS), rigid) is None
    wrong = 0.02 * rigid
    wrong[:, 1] += 3.0 * np.sin(2 * np.pi * 40 * t)  # sensor 2 reads something no rigid plate does
    sup = Supervisor(SupervisorSettings(), DT, PTS)
    k = run(sup, wrong)
    assert k is not None and sup.fault.code == "sensor_inconsistent"


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-20, 20), st.floats(-20, 20)), min_size=2, max_size=40))
def test_any_rigid_motion_in_range_never_trips(qs):
    rigid = np.array(qs) @ T.T
    rigid += 1e-6 * np.arange(rigid.size).reshape(rigid.shape)  # never exactly repeated (frozen)
    ok = np.abs(rigid).max() <= 0.99 * 20.0
    sup = Supervisor(SupervisorSettings(), DT, PTS)
    k = run(sup, rigid)
    if ok:
        assert k is None, sup.fault
    else:
        assert k is not None and sup.fault.code == "sensor_range"


def _drive(sup, peaks):
    for k, p in enumerate(peaks):
        if not sup.check_command(p, p > 20.0, 20.0, k, k * DT):
            return k
    return None


def test_growing_oscillation_trips_steady_one_does_not():
    t = np.arange(4000) * DT
    steady = np.abs(5.0 * np.sin(2 * np.pi * 10 * t))
    assert _drive(Supervisor(SupervisorSettings(), DT, PTS), steady) is None
    slow = np.abs(5.0 * np.sin(2 * np.pi * 2 * t))  # 2 Hz: half a period is 25 windows
    assert _drive(Supervisor(SupervisorSettings(), DT, PTS), slow) is None
    # quiet for 0.35 s (past the 0.25 s hold-off after a start), then an instability grows
    growing = np.concatenate([np.full(700, 0.1), np.abs(0.5 * np.exp(30 * t) * np.sin(2 * np.pi * 10 * t))])
    growing = np.minimum(growing, 19.0)
    sup = Supervisor(SupervisorSettings(), DT, PTS)
    k = _drive(sup, growing)
    assert k is not None and sup.fault.code == "oscillation", sup.fault
    assert growing[k] < 19.0 and np.all(growing[:k] < 19.0)  # caught before it reaches the limit


def test_a_single_burst_of_force_is_not_an_instability():
    """Strong floor motion: the force envelope jumps x3 within one 10 ms window and stays there
    (a burst, or the force building up as the floor starts). One horizon of growth is not an
    unstable loop; only growth sustained over two successive horizons is."""
    t = np.arange(4000) * DT
    burst = np.where(t < 0.8, 0.8, 3.0) * np.abs(np.sin(2 * np.pi * 40 * t))
    assert _drive(Supervisor(SupervisorSettings(), DT, PTS), burst) is None


def test_sustained_saturation_trips_after_saturation_time():
    sup = Supervisor(SupervisorSettings(saturation_time_s=0.025), DT, PTS)
    k = _drive(sup, np.full(200, 30.0))
    assert k == 49 and sup.fault.code == "saturation"


def test_fault_latches_first_reason_until_reset():
    sup = Supervisor(SupervisorSettings(), DT, PTS)
    sup.trip("a", "first", 1, 0.0)
    sup.trip("b", "second", 2, 0.0)
    assert sup.fault.code == "a" and sup.faults_total == 2
    sup.reset()
    assert sup.fault is None and sup.faults_total == 2


# ---------------------------------------------------------------- floor sensors (feedforward)

def _floor(sup, rows):
    return [sup.check_floor(None if r is None else np.asarray(r, dtype=float), k, k * 5e-4) for k, r in enumerate(rows)]


def test_floor_check_passes_moving_readings_and_never_trips_the_table():
    sup = Supervisor(SupervisorSettings(), 5e-4)
    rng = np.random.default_rng(3)
    assert all(_floor(sup, rng.normal(0, 0.01, (200, 4))))
    assert sup.floor_failed is None and sup.fault is None


def test_floor_failures_name_the_sensor_and_latch_until_reset():
    s = SupervisorSettings()
    rng = np.random.default_rng(4)
    cases = {
        "nan": ([0.0, np.nan, 0.0, 0.0], "floor sensor 2 reads nan"),
        "range": ([0.0, 0.0, 25.0, 0.0], "floor sensor 3 reads 25 m/s^2, beyond 19.8"),
    }
    for kind, (bad, why) in cases.items():
        sup = Supervisor(s, 5e-4)
        rows = list(rng.normal(0, 0.01, (10, 4))) + [bad] + list(rng.normal(0, 0.01, (5, 4)))
        ok = _floor(sup, rows)
        assert ok[:10] == [True] * 10 and not any(ok[10:]), kind
        assert sup.floor_failed == why and sup.fault is None
        sup.reset()
        assert sup.floor_failed is None and sup.check_floor(np.full(4, 0.001), 0, 0.0)
    sup = Supervisor(s, 5e-4)
    assert not sup.check_floor(None, 0, 0.0) and "no floor readings" in sup.floor_failed


def test_a_stuck_floor_channel_fails_after_freeze_ticks_and_all_four_read_as_stopped():
    s = SupervisorSettings(freeze_ticks=5)
    rng = np.random.default_rng(5)
    rows = rng.normal(0, 0.01, (12, 4))
    rows[4:, 1] = rows[4, 1]
    sup = Supervisor(s, 5e-4)
    ok = _floor(sup, rows)
    assert ok.index(False) == 4 + s.freeze_ticks - 1  # the 5th equal reading
    assert "floor sensor 2 repeated" in sup.floor_failed
    rows = rng.normal(0, 0.01, (12, 4))
    rows[4:] = rows[4]
    sup = Supervisor(s, 5e-4)
    _floor(sup, rows)
    assert "stopped updating" in sup.floor_failed and sup.floor_failed_channel is None


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=4, max_size=4),
                min_size=1, max_size=30))
def test_floor_check_never_raises_and_fails_exactly_on_unusable_values(rows):
    sup = Supervisor(SupervisorSettings(freeze_ticks=0), 5e-4)
    r = SupervisorSettings().range_fraction * SupervisorSettings().sensor_range_m_per_s2
    for k, row in enumerate(rows):
        ok = sup.check_floor(np.asarray(row, dtype=float), k, 0.0)
        usable = all(-r <= v <= r for v in row)
        if not usable:
            assert not ok and sup.floor_failed
            break
        assert ok
