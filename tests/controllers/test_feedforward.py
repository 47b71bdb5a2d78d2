from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.config import load_payload
from avis.controllers import design_controllers
from avis.controllers.feedforward import (FeedforwardSpec, cancelling_matrices, design_feedforward,
                                          feedforward_continuous, feedforward_spec,
                                          transmissibility_with_feedforward)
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
    """At f >> the corners, u_ff / b = Kd / (jw)^2 + Kdd / (jw) to within (w1 + 2 zeta wc) / w."""
    cfg, _ = setup
    spec = FeedforwardSpec()
    sys = feedforward_continuous(cfg.table, spec)
    Kd, Kdd = cancelling_matrices(cfg.table)
    for f in (2.0, 5.0, 20.0):
        w = 2 * np.pi * f
        H = np.asarray(sys(1j * w))
        ideal = Kd / (1j * w) ** 2 + Kdd / (1j * w)
        err = np.abs(H - ideal).max() / np.abs(ideal).max()
        bound = (2 * np.pi * spec.dc_block_hz + 2 * spec.highpass_damping * 2 * np.pi * spec.highpass_hz) / w
        assert err <= 1.2 * bound, (f, err, bound)


def test_predicted_transmissibility_targets_with_a_1_percent_calibration_error(setup):
    cfg, fb = setup
    f = np.logspace(np.log10(0.3), np.log10(390.0), 500)
    T_fb = transmissibility_with_feedforward(cfg.table, RATE, fb, None, f)
    # without feedforward it is the sampled-loop analysis's curve
    a = analyze_loop(cfg.table, RATE, fb.A, fb.B, fb.C, fb.D, freqs_hz=f)
    np.testing.assert_allclose(T_fb, a.transmissibility, rtol=1e-9)
    ff = design_feedforward(cfg.table, RATE, FeedforwardSpec(floor_sensor_gains=(1.01, 0.99, 1.01, 0.99)))
    T = transmissibility_with_feedforward(cfg.table, RATE, fb, ff, f)
    band = (f >= 2) & (f <= 8)
    assert db(T[band]).max() <= -20.0
    assert np.all(db(T) <= db(T_fb) + 1e-9)  # 0.3-390 Hz: never worse than feedback alone


def test_a_floor_sensor_offset_makes_no_lasting_force(setup):
    cfg, _ = setup
    ff = design_feedforward(cfg.table, RATE)
    b = np.full(4, 0.05)  # 0.05 m/s^2 offset on every floor sensor
    out = [ff.step(b).copy() for _ in range(int(200 * RATE))]
    assert np.abs(out[-1]).max() < 1e-3 * np.abs(np.array(out)).max()
    assert ff.settle_s == pytest.approx(5 / (0.7 * 2 * np.pi * 0.05))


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
