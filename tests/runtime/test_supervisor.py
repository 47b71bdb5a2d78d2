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
