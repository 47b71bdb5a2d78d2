"""The effect library: each effect's FRF against the plant, the simulator and its signature."""
from __future__ import annotations

import numpy as np
import pytest

from avis.plant import SEED_UPDATED, TableParameters, force_response
from avis.tools.diagnosis.effects import (FIT_MODELS, EffectInstance, Geometry, LevelStats, base_values, frf, null_instance,
                                     report_parameters)
from avis.tools.diagnosis.localise import combination_matrix
from avis.tools.identification.updating import table_frf

P = SEED_UPDATED
F = np.linspace(1.0, 900.0, 600)
B = base_values(P)


def H(effects=(), p=P, fs=None, levels=None, f=F, adc="integrating"):
    return frf(p, base_values(p), list(effects), f, levels, sample_rate_hz=fs, adc=adc)


def test_no_effect_is_the_seed_model_continuous_and_sampled():
    p = TableParameters(com_x_m=0.02, com_y_m=-0.01, spring_stiffness_N_per_m=(7000, 6900, 6950, 7100))
    assert np.allclose(H(p=p)[0], force_response(p, F, "actuator_accel"), rtol=1e-10, atol=1e-14)
    # Point-sampled, read-before-write runtime convention of avis.tools.identification.updating.table_frf.
    for adc, sensor in (("point", "point"), ("integrating", "average")):
        ref = table_frf(p, F, sample_rate_hz=2000.0, sensor=sensor)
        assert np.allclose(H(p=p, fs=2000.0, adc=adc)[0], ref, rtol=1e-8, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("inst", [
    null_instance("actuator_lag", lag_time_s=2e-4), null_instance("time_delay", delay_s=7e-4),
    null_instance("sensor_highpass", corner_hz=1.0), null_instance("plate_flex", inv_modal_mass_per_kg=0.3),
])
def test_sampled_model_converges_to_continuous_as_the_rate_rises(inst):
    Hc = H([inst])[0]
    err = [np.abs(H([inst], fs=fs)[0] - Hc).max() / np.abs(Hc).max() for fs in (2e4, 2e5)]
    # Integrating ADC and hold: one sample of delay, error proportional to T.
    assert err[1] < err[0] / 5 and err[1] < 1e-2


def test_gains_scale_one_row_or_one_column():
    Hs = H([null_instance("sensor_gain", 2, gain=0.9)])[0] / H()[0]
    assert np.allclose(Hs[:, 1, :], 0.9) and np.allclose(np.delete(Hs, 1, axis=1), 1.0)
    Ha = H([null_instance("actuator_gain", 4, gain=1.1)])[0] / H()[0]
    assert np.allclose(Ha[:, :, 3], 1.1) and np.allclose(Ha[:, :, :3], 1.0)


def test_delay_is_linear_phase_and_lag_rolls_off():
    r = H([null_instance("time_delay", delay_s=1e-3)])[0] / H()[0]
    assert np.allclose(np.abs(r), 1.0)
    assert np.allclose(np.unwrap(np.angle(r[:, 0, 0])), -2 * np.pi * F * 1e-3, atol=1e-9)
    tau = 1 / (2 * np.pi * 100.0)
    r = H([null_instance("actuator_lag", lag_time_s=tau)])[0] / H()[0]
    assert np.allclose(r[:, 0, 0], 1 / (1 + 1j * F / 100.0))


def test_highpass_acts_at_the_low_end_only():
    r = H([null_instance("sensor_highpass", corner_hz=0.5)])[0] / H()[0]
    assert abs(r[0, 0, 0] - (2j) / (1 + 2j)) < 1e-9  # 1 Hz line, corner 0.5 Hz
    assert np.all(np.abs(r[F > 50] - 1) < 0.011)


def test_plate_flex_shows_only_in_the_twist_combination():
    R = combination_matrix(P)
    rigid = np.einsum("ci,fij->fcj", R, H()[0])
    flex = np.einsum("ci,fij->fcj", R, H([null_instance("plate_flex", inv_modal_mass_per_kg=0.2,
                                                          frequency_hz=300.0, damping_ratio=0.02)])[0])
    assert np.abs(rigid[:, 3]).max() < 1e-12 * np.abs(rigid).max()  # eq. (4): no twist
    assert np.allclose(flex[:, :3], rigid[:, :3])
    peak = F[np.argmax(np.abs(flex[:, 3, 0]))]
    assert abs(peak - 300.0) < 3.0


def test_com_offset_couples_heave_and_tilt_like_the_plant():
    p = P.with_(com_x_m=0.03, com_y_m=0.01)
    Hc = H([EffectInstance("com_offset", None, {"x_m": 0.03, "y_m": 0.01})])[0]
    assert np.allclose(Hc, force_response(p, F, "actuator_accel"))
    R = combination_matrix(P)
    heave_from_pitch_force = np.einsum("i,fij,j->f", R[0], Hc, np.array([-1, -1, 1, 1.0]))
    assert np.abs(heave_from_pitch_force[-1]) > 1e-3 * np.abs(Hc[-1]).max()


def test_nonlinear_effects_depend_on_level_in_the_physical_direction():
    lv = LevelStats(np.array([[1e-5] * 4, [5e-5] * 4]), np.array([[5e-4] * 4, [3e-3] * 4]), np.array([0.5, 2.0]))
    # Cubic springs: the heave resonance moves up with level.
    Hk = H([null_instance("cubic_stiffness", k3_N_per_m3=2e11)], levels=lv)
    fine = np.linspace(5, 15, 2001)
    Hk = frf(P, B, [null_instance("cubic_stiffness", k3_N_per_m3=2e11)], fine, lv)
    heave = Hk.sum(axis=(2, 3))
    assert fine[np.argmax(np.abs(heave[1]))] > fine[np.argmax(np.abs(heave[0]))]
    # Dry friction: more damping (lower peak) at the lower level.
    Hf = frf(P, B, [null_instance("coulomb_friction", force_N=0.02)], fine, lv).sum(axis=(2, 3))
    assert np.abs(Hf[0]).max() < np.abs(Hf[1]).max()
    # Linear effects give one slice whatever the levels.
    assert H([null_instance("time_delay", delay_s=1e-4)], levels=lv).shape[0] == 1


def test_report_parameters_convert_to_contract_keys():
    out = report_parameters(EffectInstance("actuator_lag", None, {"lag_time_s": 1 / (2 * np.pi * 500)}),
                            {"lag_time_s": 1e-6})
    assert out["corner_hz"]["value"] == pytest.approx(500.0)
    out = report_parameters(null_instance("plate_flex", inv_modal_mass_per_kg=0.5), {})
    assert set(out) >= {"frequency_hz", "damping_ratio"} and out["modal_mass_kg"]["value"] == pytest.approx(2.0)
    assert set(FIT_MODELS) == {"com_offset", "plate_flex", "sensor_gain", "actuator_gain", "actuator_lag",
                            "time_delay", "sensor_highpass", "cubic_stiffness", "coulomb_friction",
                            "payload_resonance", "actuator_saturation", "sampling_offset", "sensor_lowpass", "channel_skew"}
    out = report_parameters(null_instance("actuator_saturation", inv_force_per_N=0.25), {})
    assert out["force_N"]["value"] == pytest.approx(4.0)
    out = report_parameters(null_instance("sensor_lowpass", lag_s=1 / (2 * np.pi * 700.0)), {})
    assert out["corner_hz"]["value"] == pytest.approx(700.0)


def test_integrating_adc_matches_the_simulator_exactly():
    """The diagnosis's sampled-data model and avis.drivers.sim agree on the impulse response."""
    from avis.config import load_payload
    from avis.drivers.sim.plant import SimulatedPlant
    from avis.drivers.sim.settings import ActuatorLag, FloorSettings, SensorHighpass, SimSettings, TimeDelay

    cfg = load_payload()
    n = 2**14
    u = np.zeros((n, 4))
    u[0, 1] = 1.0
    cases = [((), []),
             ((TimeDelay(6e-4),), [null_instance("time_delay", delay_s=6e-4)]),
             ((TimeDelay(1.5e-4),), [null_instance("time_delay", delay_s=1.5e-4)]),
             ((ActuatorLag(300.0), SensorHighpass(1.0)),
              [null_instance("actuator_lag", lag_time_s=1 / (2 * np.pi * 300)), null_instance("sensor_highpass", corner_hz=1.0)])]
    for sim_eff, mine in cases:
        s = SimSettings(effects=sim_eff, floor=FloorSettings(kind="none"), noise_m_per_s2_rms=0.0, quantize=False)
        y, _ = SimulatedPlant(cfg, 2000.0, s, seed=0).run(u)
        f = np.fft.rfftfreq(n, 1 / 2000.0)[1:]
        Y = np.fft.rfft(y, axis=0)[1:]
        sel = (f > 3) & (f < 900)
        Hm = frf(cfg.table, base_values(cfg.table), mine, f[sel], sample_rate_hz=2000.0)[0][:, :, 1]
        assert np.abs(Y[sel] - Hm).max() < 1e-6 * np.abs(Hm).max()
