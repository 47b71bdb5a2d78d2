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


@pytest.mark.xfail(strict=True, reason="known: a 1-2 cm/s^2 sensor offset present when the loop starts reaches the "
                   "loop shaping as a step; its offset high-pass and leaky integrator (both 0.02 Hz, 8 s) turn it "
                   "into a skyhook 'velocity' of ~0.1 m/s and the forces saturate within ~2 s. Needs the start "
                   "state to include the offset's steady state (a running mean of the readings), not done")
def test_loop_starts_with_sensor_offsets_without_saturating(tmp_path):
    loop = _run(tmp_path, "loop_shaping", SensorLowFrequency(offset_m_per_s2=OFFSETS), seconds=20.0)
    assert loop.supervisor.fault is None, loop.supervisor.fault
