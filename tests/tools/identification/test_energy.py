from __future__ import annotations

import numpy as np
import pytest

from avis.plant import TableParameters, actuator_points_m, point_map
from avis.recording import read_recording, write_recording
from avis.tools.identification.energy import kinetic_energy_J

FS = 2000.0


def _recording(tmp_path, y):
    t = np.arange(len(y)) / FS
    cols = ["t", "y1", "y2", "y3", "y4"]
    write_recording(tmp_path / "r.csv", cols, np.column_stack([t, y]), FS)
    return read_recording(tmp_path / "r.csv")


def test_a_heave_and_a_tilt_sine_give_their_kinetic_energy(tmp_path):
    """Heave at 5 Hz, amplitude a: mean KE = 1/2 m (a / w)^2 / 2; tilt likewise with J."""
    p = TableParameters()
    t = np.arange(int(60 * FS)) / FS
    a_z, a_phi = 0.02, 0.05  # m/s^2, rad/s^2
    w1, w2 = 2 * np.pi * 5.0, 2 * np.pi * 20.0
    q = np.column_stack([a_z * np.sin(w1 * t), a_phi * np.sin(w2 * t), np.zeros_like(t)])
    y = q @ point_map(actuator_points_m(p.L1_m, p.L2_m, p.a_m)).T
    ke = kinetic_energy_J([_recording(tmp_path, y)], p, (1.0, 100.0), skip_s=0.0, nperseg=8192)
    expected = 0.25 * p.mass_kg * (a_z / w1) ** 2 + 0.25 * p.inertia_xx_kgm2 * (a_phi / w2) ** 2
    assert ke.energy_J == pytest.approx(expected, rel=0.02)
    # out of band: nothing
    assert kinetic_energy_J([_recording(tmp_path, y)], p, (30.0, 100.0), skip_s=0.0).energy_J < 1e-3 * expected


def test_noise_floor_matches_white_noise_alone(tmp_path):
    p = TableParameters()
    rng = np.random.default_rng(0)
    y = 1e-3 * rng.standard_normal((int(60 * FS), 4))
    ke = kinetic_energy_J([_recording(tmp_path, y)], p, (1.0, 100.0), skip_s=0.0, noise_m_per_s2_rms=1e-3)
    assert ke.energy_J == pytest.approx(ke.noise_floor_J, rel=0.1)


def test_bad_band_and_too_little_data_are_refused(tmp_path):
    p = TableParameters()
    rec = _recording(tmp_path, np.zeros((100, 4)))
    with pytest.raises(ValueError, match="band_hz"):
        kinetic_energy_J([rec], p, (10.0, 1.0))
    with pytest.raises(ValueError, match="too little data"):
        kinetic_energy_J([rec], p)
