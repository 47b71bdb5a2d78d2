"""The simulator's measurement chain and new physics in the time domain, against the truth FRF.

The time-domain step (avis.drivers.sim.plant) and the truth FRF (avis.plant.sampled through
avis.drivers.sim.truth) are separate discretisations: an impulse run's spectrum must equal
the FRF for every chain (timing offset of either sign, point or integrating ADC, a 4th-order
anti-aliasing filter), for the payload's own resonance, and a saturation must clip.
"""
import numpy as np
import pytest

from avis.config import load_payload
from avis.drivers.sim.plant import SimulatedPlant
from avis.drivers.sim.settings import (ActuatorSaturation, FloorSettings, PayloadResonance, SamplingOffset,
                                       SensorLowpass, SimSettings, TimeDelay)

CFG = load_payload()
RATE = 2000.0


def _quiet(*effects, adc="integrating"):
    return SimSettings(effects=effects, floor=FloorSettings(kind="none"), noise_m_per_s2_rms=0.0, quantize=False,
                       adc=adc)


def _impulse_vs_frf(settings):
    n = 2**15  # long enough for the 9 Hz modes to ring down below 1e-7
    u = np.zeros((n, 4))
    u[0, 1] = 1.0
    p = SimulatedPlant(CFG, RATE, settings, seed=0)
    y, _ = p.run(u)
    f = np.fft.rfftfreq(n, 1 / RATE)[1:]
    Y = np.fft.rfft(y, axis=0)[1:]
    sel = (f > 3) & (f < 950)
    H = p.frf(f[sel])[:, :4, 1]
    return np.abs(Y[sel] - H).max() / np.abs(H).max()


@pytest.mark.parametrize("adc", ["integrating", "point"])
@pytest.mark.parametrize("effects", [(), (SamplingOffset(-0.5),), (SamplingOffset(0.4),), (SamplingOffset(2.0),),
                                     (SamplingOffset(5.0), TimeDelay(1.5e-4)), (SensorLowpass(700.0, 4),),
                                     (SensorLowpass(700.0, 4), SamplingOffset(-0.5)),
                                     (PayloadResonance(40.0, 0.03, 1.5),)],
                         ids=["none", "-0.5", "+0.4", "+2", "+5+delay", "aa700", "aa700-0.5", "payload"])
def test_time_domain_equals_truth_frf(effects, adc):
    assert _impulse_vs_frf(_quiet(*effects, adc=adc)) < 1e-6


def test_negative_offset_puts_the_force_of_row_k_into_reading_k():
    """-0.5 samples from an integrating ADC: the reading of row k averages [t_k - T/2, t_k + T/2],
    so half of force k's feedthrough is in it; without the offset none is."""
    u = np.zeros((8, 4))
    u[3, 0] = 1.0
    y0, _ = SimulatedPlant(CFG, RATE, _quiet(), seed=0).run(u)
    y1, _ = SimulatedPlant(CFG, RATE, _quiet(SamplingOffset(-0.5)), seed=0).run(u)
    assert np.all(y0[:4] == 0.0) and abs(y0[4, 0]) > 0
    assert np.all(y1[:3] == 0.0) and abs(y1[3, 0]) == pytest.approx(0.5 * abs(y0[4, 0]), rel=1e-3)


def test_lowpass_attenuates_the_images_and_is_minus_3_db_at_its_corner():
    f = np.array([5.0, 700.0])
    H0 = SimulatedPlant(CFG, 1e5, _quiet()).frf(f)[:, :4, 0]
    H1 = SimulatedPlant(CFG, 1e5, _quiet(SensorLowpass(700.0, 4))).frf(f)[:, :4, 0]
    r = np.abs(H1 / H0)
    assert r[0] == pytest.approx(1.0, abs=1e-4) and r[1] == pytest.approx(2**-0.5, rel=2e-2)


def test_payload_resonance_keeps_the_total_mass_below_and_decouples_above():
    """Below the mount's resonance the instrument moves with the plate (the mass line of the
    whole payload); far above it, the plate carries mass_kg less (heave: 4 equal forces)."""
    pr = PayloadResonance(60.0, 0.02, 3.0)
    f = np.array([30.0, 600.0])
    hi_rate = 1e5
    H0 = SimulatedPlant(CFG, hi_rate, _quiet()).frf(f)[:, :4, :].sum(axis=2).mean(axis=1)
    H1 = SimulatedPlant(CFG, hi_rate, _quiet(pr)).frf(f)[:, :4, :].sum(axis=2).mean(axis=1)
    ratio = np.abs(H1 / H0)
    # Mass line: the dynamic mass of a plate carrying m - m_p plus m_p on its mount at r = f / f_p
    # is m - m_p + m_p / (1 - r^2).
    m, mp = CFG.table.mass_kg, 3.0
    for r, got in zip(f / 60.0, ratio):
        assert got == pytest.approx(m / (m - mp + mp / (1 - r**2)), rel=0.02)


def test_actuator_saturation_clips_the_delivered_force():
    rng = np.random.default_rng(0)
    u = 3.0 * rng.standard_normal((4000, 4))
    y_free, _ = SimulatedPlant(CFG, RATE, _quiet(), seed=0).run(u)
    y_clip, _ = SimulatedPlant(CFG, RATE, _quiet(ActuatorSaturation(2.0)), seed=0).run(u)
    y_ref, _ = SimulatedPlant(CFG, RATE, _quiet(), seed=0).run(np.clip(u, -2.0, 2.0))
    np.testing.assert_array_equal(y_clip, y_ref)
    assert np.abs(y_clip - y_free).max() > 0.1 * np.abs(y_free).max()
    assert SimulatedPlant(CFG, RATE, _quiet(ActuatorSaturation(2.0))).truth()["saturation_N"] == 2.0


def test_chain_in_the_truth_report_and_bad_values_refused():
    tr = SimulatedPlant(CFG, RATE, _quiet(SamplingOffset(2.0), SensorLowpass(700.0, 4), adc="point")).truth()
    assert tr["measurement"] == {"adc": "point", "timing_offset_samples": 2.0, "antialias_hz": 700.0,
                                 "antialias_order": 4}
    with pytest.raises(ValueError, match="order"):
        SensorLowpass(700.0, 1)
    with pytest.raises(ValueError, match="offset_samples"):
        SamplingOffset(-1.5)
    with pytest.raises(ValueError, match="mass_kg"):
        SimulatedPlant(CFG, RATE, _quiet(PayloadResonance(40.0, 0.02, 50.0)))
    with pytest.raises(ValueError, match="adc"):
        SimSettings(adc="sigma-delta")
