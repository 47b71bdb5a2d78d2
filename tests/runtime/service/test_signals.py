"""The physical signals EPICS and /metrics publish, against signals whose answer is known."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families

from avis.plant import actuator_points_m
from avis.runtime.service import metrics
from avis.runtime.service.signals import (BANDS_HZ, SignalTracker, band_label, band_rms, isolation_figures,
                                          physical_signals)
from avis.runtime.service.web_analysis import OnlineTransmissibility
from avis.runtime.service.web_tap import NCOLS

FS = 2000.0
POINTS = actuator_points_m(0.3, 0.2, 0.0)


def _rows(y: np.ndarray, b: np.ndarray | None = None, u: np.ndarray | None = None) -> np.ndarray:
    rows = np.zeros((y.shape[0], NCOLS))
    rows[:, 0] = np.arange(y.shape[0])
    rows[:, 5:9] = y
    if b is not None:
        rows[:, 9:13] = b
    if u is not None:
        rows[:, 1:5] = u
    return rows


def test_band_rms_puts_each_sine_in_its_band_and_ignores_offsets():
    t = np.arange(int(8 * FS)) / FS
    y = np.column_stack([2.0 * np.sin(2 * np.pi * 4 * t) + 5.0,  # offset: not in any band
                         0.5 * np.sin(2 * np.pi * 40 * t),
                         np.sin(2 * np.pi * 4 * t) + np.sin(2 * np.pi * 40 * t),
                         np.zeros_like(t)])
    r = band_rms(y, FS)
    low, high = r[BANDS_HZ[0]], r[BANDS_HZ[1]]
    # A sine of amplitude A has rms A / sqrt(2) (Parseval over the band's lines).
    np.testing.assert_allclose(low[:3], [2 / math.sqrt(2), 0.0, 1 / math.sqrt(2)], atol=0.02)
    np.testing.assert_allclose(high[:3], [0.0, 0.5 / math.sqrt(2), 1 / math.sqrt(2)], atol=0.02)
    assert low[3] == 0.0 and high[3] == 0.0
    assert all(math.isnan(v) for v in band_rms(y[:1000], FS)[BANDS_HZ[0]])  # 0.5 s: too short for 1 Hz lines


def test_isolation_figures_read_the_online_estimate():
    rng = np.random.default_rng(3)
    n = int(30 * FS)
    b = rng.standard_normal(n)
    tf = OnlineTransmissibility(FS, POINTS, settle_s=0.0)
    tf.set_regime("passive", "default")
    # The plate moves as a tenth of the floor, all four sensors alike (pure heave): |T| = -20 dB.
    tf.feed(_rows(np.tile(0.1 * b[:, None], 4), np.tile(b[:, None], 4)))
    iso = isolation_figures(tf)
    p = iso["passive"]
    assert p.segments >= 10 and p.label == "passive (default, floor only)"  # the scope groups by what drives the table
    assert p.band_db == pytest.approx(-20.0, abs=0.05) and p.peak_db == pytest.approx(-20.0, abs=0.05)
    assert p.coherence == pytest.approx(1.0, abs=1e-6)
    assert math.isnan(iso["active"].band_db) and iso["active"].segments == 0  # not measured: NaN, not 0
    assert math.isnan(isolation_figures(None)["passive"].peak_hz)


def test_isolation_peak_finds_a_resonance():
    rng = np.random.default_rng(4)
    n = int(40 * FS)
    b = rng.standard_normal(n)
    import scipy.signal

    sos = scipy.signal.butter(2, [8.0, 10.0], btype="bandpass", fs=FS, output="sos")
    z = b + 5 * scipy.signal.sosfilt(sos, b)  # a bump near 9 Hz on top of a flat 0 dB
    tf = OnlineTransmissibility(FS, POINTS, settle_s=0.0)
    tf.set_regime("loop_shaping", "default")
    tf.feed(_rows(np.tile(z[:, None], 4), np.tile(b[:, None], 4)))
    a = isolation_figures(tf)["active"]
    assert 8.0 < a.peak_hz < 10.0 and a.peak_db > 10.0
    assert abs(a.band_db) < 3.0  # far from the bump it is the flat 0 dB


def test_tracker_keeps_the_window_and_reports_forces():
    tr = SignalTracker(FS, window_s=4.0)
    n = int(6 * FS)
    u = np.tile(np.arange(n, dtype=float)[:, None], 4) * 0 + np.array([1.0, -2.0, 0.0, 3.0])
    rows = _rows(np.zeros((n, 4)), u=u)
    for chunk in np.array_split(rows, 7):
        tr.feed(chunk)
    h = tr.history()
    assert h.shape[0] == tr.capacity_rows == int(4 * FS)
    np.testing.assert_array_equal(h[:, 0], np.arange(n - h.shape[0], n))  # the newest, oldest first
    sig = tr.signals()
    assert sig.forces_N == (1.0, -2.0, 0.0, 3.0)
    np.testing.assert_allclose(sig.force_rms_N, [1.0, 2.0, 0.0, 3.0])
    assert sig.seconds == pytest.approx(4.0)
    assert math.isnan(physical_signals(np.empty((0, NCOLS)), FS, None).forces_N[0])


def test_tracker_without_floor_sensors_has_no_transmissibility():
    config = Path(__file__).resolve().parents[3] / "config" / "default.yaml"
    st = {"mode": "passive", "payload": {"payload": "default", "config": str(config)}}
    with_floor, without = SignalTracker(FS), SignalTracker(FS, has_base=False)
    for tr in (with_floor, without):
        tr.on_status(st)
    assert with_floor.tf is not None and without.tf is None
    assert math.isnan(without.signals().isolation["passive"].band_db)


def _samples(body: bytes) -> dict:
    return {(s.name, tuple(sorted(s.labels.items()))): s.value
            for fam in text_string_to_metric_families(body.decode()) for s in fam.samples}


def test_metrics_carry_the_physical_signals():
    t = np.arange(int(8 * FS)) / FS
    y = np.tile(0.2 * np.sin(2 * np.pi * 30 * t)[:, None], 4)
    tf = OnlineTransmissibility(FS, POINTS, settle_s=0.0)
    tf.set_regime("passive", "default")
    rng = np.random.default_rng(5)
    b = rng.standard_normal(int(20 * FS))
    tf.feed(_rows(np.tile(0.1 * b[:, None], 4), np.tile(b[:, None], 4)))
    sig = physical_signals(_rows(y, u=np.full((t.size, 4), 0.5)), FS, tf)
    st = {"tick": 5, "mode": "passive", "payload": {"payload": "default"}, "forces_N": [0.0, 0.0, 0.25, 0.0]}
    m = _samples(metrics.exposition(lambda: (st, time.monotonic(), {"signals": sig})))
    name = "avis_plate_acceleration_rms_meters_per_second_squared"
    assert m[(name, (("band_hz", "10-100"), ("sensor", "y2")))] == pytest.approx(0.2 / math.sqrt(2), abs=0.005)
    assert m[(name, (("band_hz", "1-10"), ("sensor", "y2")))] < 1e-3
    assert m[("avis_force_newtons", (("actuator", "3"),))] == 0.25
    assert m[("avis_force_rms_newtons", (("actuator", "1"),))] == pytest.approx(0.5)
    assert m[("avis_transmissibility_band_db", (("band_hz", "10-100"), ("side", "passive")))] == pytest.approx(
        -20.0, abs=0.1)
    assert m[("avis_transmissibility_segments", (("side", "passive"),))] >= 5
    assert math.isnan(m[("avis_transmissibility_peak_hz", (("side", "active"),))])
    # Without the tap (no signals) the status's forces are still there, the rest is absent.
    m = _samples(metrics.exposition(lambda: (st, time.monotonic(), {})))
    assert m[("avis_force_newtons", (("actuator", "3"),))] == 0.25 and (name, (("band_hz", "1-10"),
                                                                              ("sensor", "y1"))) not in m
    assert band_label((1.0, 10.0)) == "1-10"
