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
    of ~drift * tau^2 (tau = 8 s), measured ~6.7 N after 300 s with the random walk on top."""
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


def _forces(path):
    _, cols = join_session(read_session(path))
    return np.column_stack([cols[f"u{i}"] for i in range(1, 5)])


def test_loop_starts_with_sensor_offsets_without_saturating(tmp_path):
    """1-2 cm/s^2 offsets present when the loop starts: the start state holds their steady state
    (the first reading taken as the offset, StepController.initialize), so the 0.02 Hz high-pass
    and leak never see them as a step. The controller is linear and blocks DC: the forces are
    those of the same run without offsets, up to the first reading's vibration and noise taken
    for offset (a step of ~1e-4 m/s^2, not the ~0.1 m/s skyhook 'velocity' a 1-2 cm/s^2 step
    would make, which saturates the 20 N actuators within ~2 s)."""
    loop = _run(tmp_path / "offsets", "loop_shaping", SensorLowFrequency(offset_m_per_s2=OFFSETS), seconds=20.0)
    assert loop.supervisor.fault is None, loop.supervisor.fault
    assert loop.limiter.saturated_ticks == 0
    clean = _run(tmp_path / "none", "loop_shaping", SensorLowFrequency(), seconds=20.0)
    u, u0 = _forces(tmp_path / "offsets"), _forces(tmp_path / "none")
    diff = np.abs(u - u0).max()
    print(f"offsets: peak {np.abs(u).max():.3f} N, without {np.abs(u0).max():.3f} N, largest difference {diff:.4f} N")
    assert clean.supervisor.fault is None
    assert diff < 0.01 * loop.limiter.force_limit_N
