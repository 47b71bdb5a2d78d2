from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.config import load_payload
from avis.controllers import design_controllers
from avis.controllers.feedforward import (FeedforwardSpec, cancelling_matrices, design_feedforward,
                                          feedforward_continuous, feedforward_spec,
                                          random_walk_force_rms, transmissibility_with_feedforward)
from avis.controllers.sampled import analyze_loop
from avis.controllers.spec import DesignError
from avis.plant import db
from avis.plant.model import build_matrices

RATE = 2000.0


@pytest.fixture(scope="module")
def setup():
    cfg = load_payload(None)
    fb = design_controllers(cfg, RATE).make("loop_shaping")
    return cfg, fb


def test_cancelling_forces_undo_the_floors_spring_and_damper_forces(setup):
    """Fu u_ff = -(Fd d + Fdd d') exactly (seed eq. 20): Fu has full row rank."""
    cfg, _ = setup
    m = build_matrices(cfg.table)
    Kd, Kdd = cancelling_matrices(cfg.table)
    np.testing.assert_allclose(m.Fu @ Kd, -m.Fd, atol=1e-9 * np.abs(m.Fd).max())
    np.testing.assert_allclose(m.Fu @ Kdd, -m.Fdd, atol=1e-9 * np.abs(m.Fdd).max())
    # heave, equal floor motion: the four mounts' k + ka (seed eq. 25) and Da (eq. 26)
    p = cfg.table
    assert np.sum(Kd @ np.ones(4)) == pytest.approx(-(p.springs_N_per_m.sum() + 4 * p.actuator_stiffness_N_per_m))


def test_continuous_filter_is_the_double_integral_above_its_corners(setup):
    """At f >> the corners, u_ff / b = Kd / (jw)^2 + Kdd / (jw) to within (2 w1 + 2 zeta wc) / w
    (the second-order DC blocker's two poles and the high-pass's)."""
    cfg, _ = setup
    spec = FeedforwardSpec()
    sys = feedforward_continuous(cfg.table, spec)
    Kd, Kdd = cancelling_matrices(cfg.table)
    for f in (2.0, 5.0, 20.0):
        w = 2 * np.pi * f
        H = np.asarray(sys(1j * w))
        ideal = Kd / (1j * w) ** 2 + Kdd / (1j * w)
        err = np.abs(H - ideal).max() / np.abs(ideal).max()
        bound = (2 * 2 * np.pi * spec.dc_block_hz + 2 * spec.highpass_damping * 2 * np.pi * spec.highpass_hz) / w
        assert err <= 1.2 * bound, (f, err, bound)


def test_predicted_transmissibility_targets_with_a_1_percent_calibration_error(setup):
    """Issue 16: <= -10 dB over 2-8 Hz. With the 0.1 Hz corners the worst is at 2 Hz, -16.6 dB
    (the filter's phase lead there alone allows -15.4 dB; 0.05 Hz corners gave -22 dB but let the
    floor sensors' random walk saturate the actuators): asserted with 1 dB of margin to that."""
    cfg, fb = setup
    f = np.logspace(np.log10(0.3), np.log10(390.0), 500)
    T_fb = transmissibility_with_feedforward(cfg.table, RATE, fb, None, f)
    # without feedforward it is the sampled-loop analysis's curve
    a = analyze_loop(cfg.table, RATE, fb.A, fb.B, fb.C, fb.D, freqs_hz=f)
    np.testing.assert_allclose(T_fb, a.transmissibility, rtol=1e-9)
    ff = design_feedforward(cfg.table, RATE, FeedforwardSpec(floor_sensor_gains=(1.01, 0.99, 1.01, 0.99)))
    T = transmissibility_with_feedforward(cfg.table, RATE, fb, ff, f)
    band = (f >= 2) & (f <= 8)
    assert db(T[band]).max() <= -15.5
    assert np.all(db(T) <= db(T_fb) + 1e-9)  # 0.3-390 Hz: never worse than feedback alone


def test_a_floor_sensor_offset_makes_no_lasting_force(setup):
    cfg, _ = setup
    ff = design_feedforward(cfg.table, RATE)
    b = np.full(4, 0.05)  # 0.05 m/s^2 offset on every floor sensor
    out = [ff.step(b).copy() for _ in range(int(200 * RATE))]
    assert np.abs(out[-1]).max() < 1e-3 * np.abs(np.array(out)).max()
    w = 2 * np.pi * FeedforwardSpec().dc_block_hz
    # the DC blocker's double pole decays as (1 + w t) e^(-w t): below 1 % after w t = 6.64
    assert ff.settle_s == pytest.approx(max(6.64 / w, 5 / (0.7 * 2 * np.pi * FeedforwardSpec().highpass_hz)))


def test_a_floor_sensor_drift_makes_no_lasting_force(setup):
    """A reading ramp r t (a drifting sensor): with the second-order DC blocker the final value
    of the integrated displacement, lim s H(s) r / s^4, is zero; a first-order blocker would
    leave r / (w1 wc^2) ~ 3 mm for r = 1e-4 m/s^2/s, tens of newtons through the mounts."""
    cfg, _ = setup
    ff = design_feedforward(cfg.table, RATE)
    r = 1e-4
    t = np.arange(int(300 * RATE)) / RATE
    out = np.array([ff.step(np.full(4, r * tk)).copy() for tk in t])
    Kd, _ = cancelling_matrices(cfg.table)
    spec = FeedforwardSpec()
    w1, wc = 2 * np.pi * spec.dc_block_hz, 2 * np.pi * spec.highpass_hz
    first_order = np.abs(Kd @ np.full(4, r / (w1 * wc**2))).max()
    assert first_order > 5.0  # what the drift would cost without the second pole
    # The ramp's start (a kink at t = 0) is a transient, peaking ~10 s in and mostly gone by the
    # time the runtime applies the output (settle_s); what stays is the final value, zero.
    peak = np.abs(out).max()
    assert np.abs(out[t >= ff.settle_s]).max() < 0.1 * peak
    assert np.abs(out[t >= 290.0]).max() < 1e-6 * first_order


def test_random_walk_force_scales_with_the_corners_to_the_minus_2_5(setup):
    """The floor sensors' bias random walk through the double integration: force rms linear in
    sigma and ~ corner^-2.5 (variance sigma^2 / wc^5, set at the corners); at the 0.1 Hz default
    about 1 N per actuator for 1e-4 m/s^2/sqrt(s), at 0.05 Hz over 5 N."""
    cfg, _ = setup
    lo = design_feedforward(cfg.table, RATE, FeedforwardSpec(dc_block_hz=0.05, highpass_hz=0.05))
    hi = design_feedforward(cfg.table, RATE, FeedforwardSpec(dc_block_hz=0.1, highpass_hz=0.1))
    f_lo, f_hi = random_walk_force_rms(lo, 1e-4), random_walk_force_rms(hi, 1e-4)
    np.testing.assert_allclose(f_lo / f_hi, 2**2.5, rtol=0.03)
    np.testing.assert_allclose(random_walk_force_rms(hi, 2e-4), 2 * f_hi, rtol=1e-9)
    assert 0.5 < f_hi.max() < 2.0 and f_lo.min() > 5.0
    # and the simulation agrees: 200 s of a random walk through the filter, rms after settling
    rng = np.random.default_rng(5)
    n = int(400 * RATE)
    b = np.cumsum(rng.normal(scale=1e-4 / np.sqrt(RATE), size=(n, 4)), axis=0)
    out = np.array([hi.step(bk).copy() for bk in b])
    rms = np.sqrt((out[int(50 * RATE):] ** 2).mean(axis=0))
    assert np.all(np.abs(rms / f_hi - 1) < 0.5), (rms, f_hi)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=0, max_size=6))
def test_bad_calibration_is_refused_naming_the_key(gains):
    ok = len(gains) == 4 and all(np.isfinite(g) and g > 0 for g in gains)
    if ok:
        assert FeedforwardSpec(floor_sensor_gains=tuple(gains)).floor_sensor_gains == tuple(float(g) for g in gains)
    else:
        with pytest.raises(DesignError, match="controllers.feedforward.floor_sensor_gains"):
            FeedforwardSpec(floor_sensor_gains=tuple(gains))  # type: ignore[arg-type]


def test_spec_from_the_payload_file(tmp_path):
    text = (load_payload(None).path and open(load_payload(None).path).read())
    head, sep, rest = text.partition("\ncontrollers:\n")
    p = tmp_path / "p.yaml"
    p.write_text(f"{head}{sep}  feedforward:\n    highpass_hz: 0.1\n    floor_sensor_gains: [1, 1, 1.02, 1]\n{rest}")
    spec = feedforward_spec(load_payload(p))
    assert spec.highpass_hz == 0.1 and spec.floor_sensor_gains == (1.0, 1.0, 1.02, 1.0)
    p.write_text(f"{head}{sep}  feedforward:\n    delay_samples: 9\n{rest}")
    with pytest.raises(Exception, match="delay_samples"):
        feedforward_spec(load_payload(p))
