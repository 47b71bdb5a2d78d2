from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.config import load_payload
from avis.drivers.sim.lowfreq import LowFrequencyErrors, SensorLowFrequency
from avis.drivers.sim.plant import SimulatedPlant
from avis.drivers.sim.settings import SimSettings

FS = 2000.0


def test_flicker_noise_has_the_asked_1_over_f_density():
    g = LowFrequencyErrors(SensorLowFrequency(flicker_m_per_s2_per_sqrt_hz=1e-5), FS, np.random.default_rng(0))
    x = np.vstack([g.block(4096) for _ in range(300)])
    f, P = scipy.signal.welch(x, fs=FS, nperseg=1 << 16, axis=0)
    for fx in (0.3, 1.0, 10.0, 100.0):
        sel = (f > fx / 1.3) & (f < fx * 1.3)
        asd = np.sqrt(P[sel].mean())
        assert asd == pytest.approx(1e-5 / np.sqrt(fx), rel=0.15), fx
    # independent realizations per reading
    assert abs(np.corrcoef(x[:, 0], x[:, 5])[0, 1]) < 0.1


def test_offset_drift_and_random_walk():
    s = SensorLowFrequency(offset_m_per_s2=0.01, drift_m_per_s2_per_s=(1e-3,) * 4 + (0.0,) * 4,
                           random_walk_m_per_s2_per_sqrt_s=1e-3)
    walks = []
    for seed in range(40):
        g = LowFrequencyErrors(s, FS, np.random.default_rng(seed))
        x = np.vstack([g.block(2000) for _ in range(10)])  # 10 s, blocks join
        walks.append(x[-1] - 0.01 - np.array([1e-3 * (len(x) - 1) / FS] * 4 + [0.0] * 4))
    w = np.array(walks)
    assert np.std(w) == pytest.approx(1e-3 * np.sqrt(10.0), rel=0.2)  # sqrt(t) growth
    assert abs(np.mean(w)) < 3 * 1e-3 * np.sqrt(10.0) / np.sqrt(w.size)


def test_off_by_default_and_the_plant_readings_do_not_move():
    cfg = load_payload(None)
    assert not SimSettings().sensor_lowfreq.enabled
    a = SimulatedPlant(cfg, FS, SimSettings.from_config(cfg), 3)
    b = SimulatedPlant(cfg, FS, SimSettings.from_config(cfg).with_(sensor_lowfreq=SensorLowFrequency(
        offset_m_per_s2=0.02)), 3)
    ya, _ = a.run(np.zeros((500, 4)))
    yb, _ = b.run(np.zeros((500, 4)))
    np.testing.assert_allclose(yb - ya, 0.02, atol=1e-5)  # same white noise and floor, plus the offset


@settings(max_examples=40, deadline=None)
@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                 st.lists(st.floats(width=32, allow_nan=False, allow_infinity=False), min_size=0, max_size=10)))
def test_bad_values_are_refused_with_the_key(value):
    ok = (isinstance(value, float) and np.isfinite(value)) or (isinstance(value, list) and len(value) == 8)
    if ok:
        SensorLowFrequency(offset_m_per_s2=value)  # type: ignore[arg-type]
    else:
        with pytest.raises(ValueError, match="sensor_lowfreq.offset_m_per_s2"):
            SensorLowFrequency(offset_m_per_s2=value)  # type: ignore[arg-type]
