"""The tuned loop (leak 0.02 Hz) and the floor feedforward against accelerometers that behave as
real ones do at low frequency: offset, a slow drift, a bias random walk and 1/f noise on every
reading (y1..y4 and b1..b4; avis.drivers.sim.lowfreq), in lockstep with the simulated plant.

Values (a good MEMS or a piezo-electric accelerometer with its charge amplifier): offsets 5-20
mm/s^2, drift 1e-4 m/s^2 per s, random walk 1e-4 m/s^2/sqrt(s), 1/f noise 1e-5 m/s^2/sqrt(Hz)
at 1 Hz (corner with the 1e-4 m/s^2-per-sample white noise near 10 Hz).
"""
from __future__ import annotations

import numpy as np
import pytest

from avis.config import load_payload
from avis.drivers.sim.lowfreq import SensorLowFrequency
from avis.drivers.sim.settings import SimSettings
from avis.runtime.session import join_session, read_session

from conftest import lockstep

pytestmark = pytest.mark.hil

#: Drift, random walk and 1/f noise; no offset (a piezo-electric sensor's charge amplifier
#: blocks DC; see the offset test below).
DRIFTING = SensorLowFrequency(drift_m_per_s2_per_s=1e-4, random_walk_m_per_s2_per_sqrt_s=1e-4,
                              flicker_m_per_s2_per_sqrt_hz=1e-5)
#: A MEMS sensor's offsets on top.
OFFSETS = (0.01, -0.02, 0.015, 0.005, -0.01, 0.02, 0.005, -0.015)


def _run(tmp_path, mode, lowfreq, seconds=300.0):
    cfg = load_payload(None)
    sim = SimSettings.from_config(cfg).with_(sensor_lowfreq=lowfreq)
    loop, _ = lockstep(tmp_path, sim_settings=sim)
    loop.set_mode(mode)
    loop.run_for(seconds)
    loop.recorder.close()
    return loop


@pytest.mark.parametrize("mode", ["loop_shaping", "loop_shaping+ff"])
def test_loop_stays_bounded_with_drift_random_walk_and_flicker(tmp_path, mode):
    """300 s of simulated time: no fault, no saturation, and the slow force the errors cause (the
    10 s mean of each actuator's force) stays below half the 20 N limit. Not small: the 0.02 Hz
    offset high-pass and leak turn the 1e-4 m/s^2/s drift into a constant skyhook "velocity"
    of ~drift * tau^2 (tau = 8 s), measured ~6.7 N after 300 s with the random walk on top. With
    the feedforward, the floor sensors' drift gives no lasting force (second-order DC blocker) and
    their random walk ~1 N rms per actuator at the 0.1 Hz corners (5.7 N at 0.05 Hz, which
    saturated at ~98 s; avis.controllers.feedforward.random_walk_force_rms)."""
    loop = _run(tmp_path, mode, DRIFTING)
    assert loop.supervisor.fault is None, loop.supervisor.fault
    assert loop.supervisor.floor_failed is None
    assert loop.limiter.saturated_ticks == 0
    t, cols = join_session(read_session(tmp_path))
    u = np.column_stack([cols[f"u{i}"] for i in range(1, 5)])
    n = int(10 * 2000)
    slow = np.array([u[k:k + n].mean(axis=0) for k in range(0, len(u) - n, n)])
    print(f"{mode}: largest 10 s mean force {np.abs(slow).max():.4f} N, peak {np.abs(u).max():.3f} N")
    assert np.abs(slow).max() < 10.0


def _forces(directory):
    _, cols = join_session(read_session(directory))
    return np.column_stack([cols[f"u{i}"] for i in range(1, 5)])


def _notes(directory):
    return [r.meta.get("notes", "") for r in read_session(directory)]


#: Passive time before the switch-on: the estimator's 3 s settling and its 10 s window, and a
#: little (avis.runtime.offset).
QUIET_S = 14.0


def test_loop_starts_with_sensor_offsets_without_saturating(tmp_path):
    """Passive for 14 s, then loop shaping with 1-2 cm/s^2 offsets on every sensor: the controller
    starts in the offsets' steady state, taken from a quiet passive window (the plate on its
    springs has no mean acceleration), so the forces are those of the same run without offsets,
    up to the window's mean of the true acceleration (~3e-5 m/s^2). Started without it, the
    0.02 Hz high-pass and leak see the offset as a step and the 20 N actuators saturate in ~2 s."""
    runs = {}
    for name, lowfreq in (("offsets", SensorLowFrequency(offset_m_per_s2=OFFSETS)), ("none", SensorLowFrequency())):
        cfg = load_payload(None)
        sim = SimSettings.from_config(cfg).with_(sensor_lowfreq=lowfreq)
        loop, _ = lockstep(tmp_path / name, sim_settings=sim)
        loop.run_for(QUIET_S)
        loop.set_mode("loop_shaping")
        loop.run_for(20.0)
        loop.recorder.close()
        assert loop.supervisor.fault is None, loop.supervisor.fault
        assert loop.limiter.saturated_ticks == 0
        runs[name] = loop
    est = runs["offsets"].offsets.estimate
    assert est is not None
    err = np.abs(est.offset_m_per_s2 - np.asarray(OFFSETS[:4])).max()
    assert err < 2e-4, est
    assert any("steady state of the sensor offsets" in n for n in _notes(tmp_path / "offsets"))
    u, u0 = _forces(tmp_path / "offsets"), _forces(tmp_path / "none")
    diff = np.abs(u - u0).max()
    print(f"offsets: estimate error {err:.2e} m/s^2, peak {np.abs(u).max():.3f} N, "
          f"without {np.abs(u0).max():.3f} N, largest difference {diff:.4f} N")
    assert diff < 0.01 * runs["offsets"].limiter.force_limit_N


def test_switch_on_at_start_has_no_estimate_and_says_so(tmp_path):
    """At t = 0 nothing quiet has been seen: the controller starts without an offset (as before
    the estimator existed) and the segment's notes say so; with offsets that saturates, which is
    why the daemon should be left passive for the estimator's window first."""
    loop = _run(tmp_path, "loop_shaping", SensorLowFrequency(), seconds=1.0)
    assert loop.offsets.estimate is None
    assert any("no quiet offset estimate" in n for n in _notes(tmp_path))


def test_an_excitation_freezes_the_estimate(tmp_path):
    """Commissioning's pattern: quiet, then a multisine with 0.25 Hz lines while passive, then the
    switch-on right after it. The estimate is the one from before the excitation, never a mean
    over the injected motion (which made the commissioning verification saturate)."""
    from avis.runtime.excitation import ExcitationSpec
    cfg = load_payload(None)
    sim = SimSettings.from_config(cfg).with_(sensor_lowfreq=SensorLowFrequency(offset_m_per_s2=OFFSETS))
    loop, _ = lockstep(tmp_path, sim_settings=sim)
    loop.run_for(QUIET_S)
    before = loop.offsets.estimate
    assert before is not None
    loop.start_excitation(ExcitationSpec(kind="multisine", level_N=1.5, channels=(1, 2, 3, 4), f_lo_hz=1.0, f_hi_hz=100.0,
                                         period_s=4.0, periods_per_block=1, seed=1, identify=False))
    loop.run_for(8.0)
    assert loop.offsets.estimate is before  # frozen while exciting
    loop.stop_excitation()
    loop.set_mode("loop_shaping")
    loop.run_for(10.0)
    loop.recorder.close()
    assert loop.offsets.estimate is before
    assert loop.supervisor.fault is None, loop.supervisor.fault
    assert loop.limiter.saturated_ticks == 0
