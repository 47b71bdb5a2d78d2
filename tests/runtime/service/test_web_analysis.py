"""What the live page shows, checked against signals whose answer is known."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from avis.plant import actuator_points_m
from avis.runtime.service.web_analysis import OnlineTransmissibility, TraceDecimator, amplitude_spectra, log_thin
from avis.runtime.service.web_tap import NCOLS

FS = 2000.0


def _rows(y: np.ndarray, b: np.ndarray, u: np.ndarray | None = None, t0: int = 0) -> np.ndarray:
    n = y.shape[0]
    rows = np.zeros((n, NCOLS))
    rows[:, 0] = np.arange(t0, t0 + n)
    rows[:, 5:9] = y
    rows[:, 9:13] = b
    if u is not None:
        rows[:, 1:5] = u
    return rows


def test_decimated_traces_keep_the_band_and_do_not_alias():
    t = np.arange(8000) / FS
    dec = TraceDecimator(FS, 200.0)
    low = np.sin(2 * np.pi * 5 * t)
    high = np.sin(2 * np.pi * 310 * t)  # would fold onto 10 Hz at 200 samples/s without the filter
    out = []
    for chunk in np.array_split(np.arange(t.size), 37):  # uneven blocks, as the pump reads them
        out.append(dec.feed(_rows(np.column_stack([low, high, low, high])[chunk], np.zeros((chunk.size, 4)),
                                  t0=int(chunk[0]))))
    y0 = np.concatenate([o["y"][0] for o in out])
    y1 = np.concatenate([o["y"][1] for o in out])
    tt = np.concatenate([o["t"] for o in out])
    assert dec.factor == 10 and y0.size == 800
    np.testing.assert_allclose(np.diff(tt), 1 / 200.0)  # uniform across block boundaries
    assert 0.9 < np.abs(y0[200:]).max() < 1.1             # 5 Hz passes
    assert np.abs(y1[200:]).max() < 0.01                  # 310 Hz is gone, not aliased


def test_spectra_find_a_tone_at_its_level():
    t = np.arange(16384) / FS
    a = 0.3
    y = np.column_stack([a * np.sin(2 * np.pi * 50 * t)] * 4) + 1e-6 * np.random.default_rng(0).standard_normal((t.size, 4))
    s = amplitude_spectra(_rows(y, np.zeros_like(y)), FS)
    f = np.array(s["f"])
    asd = np.array(s["y"][0])
    k = int(np.argmax(asd))
    assert abs(f[k] - 50) <= s["resolution_hz"]
    # A sine of amplitude a has power a^2/2 in the line's equivalent noise bandwidth (Hann 1.5 lines).
    power = asd[k] ** 2 * 1.5 * s["resolution_hz"]
    assert abs(10 * np.log10(power / (a ** 2 / 2))) < 1.5
    assert all(v is None or np.isnan(v) for v in s["u"][0])  # forces at rest: gaps, not 1e-150


def test_online_transmissibility_recovers_a_known_resonance_and_keeps_sides_apart():
    pts = actuator_points_m(0.6, 0.4, 0.05)
    rng = np.random.default_rng(1)
    n = int(40 * FS)
    b = rng.standard_normal(n)
    # Plate heave = floor through a 9 Hz, zeta 0.05 resonance (the passive mount's shape).
    w0, zeta = 2 * np.pi * 9.0, 0.05
    bz, az = scipy.signal.bilinear([2 * zeta * w0, w0 ** 2], [1, 2 * zeta * w0, w0 ** 2], FS)
    z = scipy.signal.lfilter(bz, az, b)
    tf = OnlineTransmissibility(FS, pts, nperseg=8192, settle_s=0.5)
    tf.set_regime("passive", "default")
    for k, chunk in enumerate(np.array_split(np.arange(n), 200)):
        tf.feed(_rows(np.repeat(z[chunk, None], 4, axis=1), np.repeat(b[chunk, None], 4, axis=1), t0=int(chunk[0])))
    d = tf.to_dict()
    f = np.array(d["f"])
    meas = np.array(d["passive"]["db"])
    _, h = scipy.signal.freqz(bz, az, worN=f, fs=FS)
    sel = (f > 2) & (f < 100)
    np.testing.assert_allclose(meas[sel], 20 * np.log10(np.abs(h[sel])), atol=1.0)
    coh = np.array(d["passive"]["coherence"])[sel]
    # Near 1 (a noise-free linear system), lowest at the resonance where the phase turns within a line.
    assert np.median(coh) > 0.99 and coh.min() > 0.85 and d["passive"]["segments"] > 15
    # A switch to an active mode starts an active estimate; the passive one stays on show.
    tf.set_regime("loop_shaping", "default")
    tf.feed(_rows(np.zeros((int(12 * FS), 4)) + rng.standard_normal((int(12 * FS), 1)) * 1e-3,
                  np.repeat(rng.standard_normal((int(12 * FS), 1)), 4, axis=1)))
    d2 = tf.to_dict()
    assert d2["passive"]["segments"] == d["passive"]["segments"] and "active" in d2
    # Back to passive: the old passive curve stays until the new one has its own averages.
    tf.set_regime("passive", "default")
    assert tf.to_dict()["passive"]["segments"] == d["passive"]["segments"]


def test_fault_rows_never_enter_the_estimate():
    pts = actuator_points_m(0.6, 0.4, 0.05)
    tf = OnlineTransmissibility(FS, pts, nperseg=1024, settle_s=0.0)
    tf.set_regime("passive", "p")
    rows = _rows(np.ones((5000, 4)), np.ones((5000, 4)))
    rows[:, 17] = 1.0  # latched the whole time
    tf.feed(rows)
    assert "passive" not in tf.to_dict()


def test_log_thin_is_sorted_unique_and_spans_the_range():
    f = np.fft.rfftfreq(8192, 1 / FS)
    idx = log_thin(f, 300)
    assert np.all(np.diff(idx) > 0) and f[idx[0]] == f[1] and f[idx[-1]] == f[-1] and len(idx) <= 300


def test_an_excitation_never_replaces_the_floor_only_curve():
    """Commissioning drives the actuators while the floor moves: plate over floor heave is then
    no transmissibility. It goes to its own side; the clean passive curve stays, and rows whose
    excitation column is on are kept out of a floor-only regime the status has not left yet."""
    pts = actuator_points_m(0.6, 0.4, 0.05)
    rng = np.random.default_rng(2)
    n = int(12 * FS)
    w0, zeta = 2 * np.pi * 9.0, 0.05
    bz, az = scipy.signal.bilinear([2 * zeta * w0, w0 ** 2], [1, 2 * zeta * w0, w0 ** 2], FS)

    def block(excited: bool) -> np.ndarray:
        b = rng.standard_normal(n)
        z = scipy.signal.lfilter(bz, az, b)
        rows = _rows(np.repeat(z[:, None], 4, axis=1), np.repeat(b[:, None], 4, axis=1))
        if excited:  # the actuators shake the plate and, through the mounts' reaction, the floor
            e = rng.standard_normal(n)
            rows[:, 13:17] = e[:, None]
            rows[:, 5:9] += 30 * e[:, None]
            rows[:, 9:13] -= 3 * e[:, None]
        return rows

    tf = OnlineTransmissibility(FS, pts, nperseg=2048, settle_s=0.0)
    tf.set_regime("passive", "default")
    for chunk in np.array_split(block(False), 20):
        tf.feed(chunk)
    clean = tf.to_dict()["passive"]
    # The excitation has started but the status still says floor only: those rows are dropped.
    tf.feed(block(True))
    assert tf.to_dict()["passive"]["segments"] == clean["segments"]
    tf.set_regime("passive", "default", excited=True)
    for chunk in np.array_split(block(True), 20):
        tf.feed(chunk)
    d = tf.to_dict()
    assert d["passive"] == clean and "actuator excitation" in d["passive_excited"]["label"]
    f = np.array(d["f"])
    sel = (f > 100) & (f < 200)
    # Excited, the ratio is nowhere near the mount's (it is what the issue saw: far off above 100 Hz) ...
    _, h = scipy.signal.freqz(bz, az, worN=f, fs=FS)
    model = 20 * np.log10(np.abs(h))
    assert np.median(np.abs(np.array(d["passive_excited"]["db"])[sel] - model[sel])) > 10
    # ... while the floor-only curve still follows it.
    assert np.median(np.abs(np.array(d["passive"]["db"])[sel] - model[sel])) < 1.5


def test_traces_carry_every_channel_and_the_rigid_body_coordinates():
    pts = actuator_points_m(0.6, 0.4, 0.05)
    dec = TraceDecimator(FS, 200.0)
    dec.set_geometry(pts)
    # A pure heave of 1 m/s^2 (all four sensors alike), floor 2, forces 3, excitation 4, faulted.
    rows = _rows(np.ones((4000, 4)), 2 * np.ones((4000, 4)), 3 * np.ones((4000, 4)))
    rows[:, 13:17] = 4.0
    rows[2000:, 17] = 1.0
    m = dec.feed(rows)
    assert len(m["t"]) == 400 and {k: len(m[k]) for k in "yube g".replace(" ", "")} == dict.fromkeys("yubeg", 4)
    for key, want in (("y", 1.0), ("b", 2.0), ("u", 3.0), ("e", 4.0)):
        np.testing.assert_allclose(np.array(m[key])[:, -1], want, rtol=1e-6)
    g = np.array(m["g"])[:, -1]
    np.testing.assert_allclose(g, [1.0, 0.0, 0.0, 0.0], atol=1e-9)  # heave only: no tilt, no twist
    # A twist pattern (+,-,+,-) on the seed's symmetric layout is no rigid motion: twist only.
    dec2 = TraceDecimator(FS, 200.0)
    dec2.set_geometry(pts)
    g2 = np.array(dec2.feed(_rows(np.tile([1.0, -1.0, 1.0, -1.0], (4000, 1)), np.zeros((4000, 4))))["g"])[:, -1]
    np.testing.assert_allclose(g2[:3], 0.0, atol=1e-9)
    assert abs(g2[3]) == pytest.approx(2.0, rel=1e-6)  # |w . y| with w = (+,-,+,-)/2
    assert m["fault"][0] == 0 and m["fault"][-1] == 1
