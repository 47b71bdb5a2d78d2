"""Model updating's own checks: never worse than the start, too-short data refused, and what a
payload file may be written from (avis.tools.identification.checks)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.plant import SEED_PRE_UPDATE, SEED_UPDATED
from avis.tools.identification.checks import failed_checks
from avis.tools.identification.frf import FrfEstimate, estimate_frf
from avis.tools.identification.updating import table_frf, update_parameters

from tests.identify_data import simulate_table

FS = 2000.0


def _sampled_data(truth, adc: str, offset_samples: float, slope: float, rel_noise: float, seed: int) -> FrfEstimate:
    """FRFs of a recording with some convention and timing offset, noise shaped like an
    excitation spectrum f^slope (coloured: the std of each line follows the input's level)."""
    from avis.tools.identification.updating import sampled_frf
    from avis.plant import state_space

    f = np.arange(1.0, 100.0, 0.125)
    ss = state_space(truth)
    C, D = ss.output("actuator_accel")
    H = sampled_frf(ss.A, ss.B_u, C, D[:, :4], f, FS, "point" if adc == "point" else "average",
                    delay_s=offset_samples / FS)
    rng = np.random.default_rng(seed)
    std = rel_noise * np.abs(H).mean(axis=(1, 2), keepdims=True) * (f / 10.0)[:, None, None] ** (-slope)
    std = np.broadcast_to(std, H.shape)
    Hn = H + std / np.sqrt(2) * (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape))
    coh = 1.0 / (1.0 + (std / np.abs(H)) ** 2)
    return FrfEstimate(freqs_hz=f, H=Hn, coherence=coh, multiple_coherence=coh.min(axis=2), n_averages=20.0,
                       H_std=std, output_kind="actuator_accel", sample_rate_hz=FS)


@settings(max_examples=12, deadline=None)
@given(adc=st.sampled_from(["point", "integrating"]), offset=st.floats(-0.5, 3.0),
       slope=st.floats(-1.0, 1.0), noise=st.floats(1e-3, 0.1), seed=st.integers(0, 2**16),
       assumed=st.sampled_from(["average", "point"]), fit_offset=st.booleans())
def test_never_returns_a_misfit_above_the_start(adc, offset, slope, noise, seed, assumed, fit_offset):
    """Whatever convention and timing the data have and whatever spectrum the excitation had,
    the result is never worse than where it started, on either measure, and says so; also when
    the timing offset is fitted (from a grid's best point, judged against offset 0)."""
    data = _sampled_data(SEED_PRE_UPDATE, adc, offset, slope, noise, seed)
    res = update_parameters(data, SEED_UPDATED, sensor=assumed, leakage=False,
                            timing_offset="fit" if fit_offset else 0.0)
    assert res.timing_offset_start == 0.0
    assert res.residual_after <= res.residual_before
    assert res.chi2_after <= res.chi2_before
    if res.kept_start:
        assert res.values == res.values0 and res.timing_offset_samples == 0.0
        assert any("worse" in why for why in failed_checks(res))


@pytest.mark.parametrize("adc,offset", [("integrating", -0.5), ("integrating", 2.0), ("point", 5.0), ("point", 0.0)])
def test_the_timing_offset_is_fitted_with_the_parameters(adc, offset):
    """Readings early or late by fractions or several samples (a phase that wraps within the
    band): fitted jointly, the offset and k, ka, Da are recovered and the fit passes its checks;
    held at 0 the same data fail them."""
    data = _sampled_data(SEED_PRE_UPDATE, adc, offset, 0.0, 0.01, 7)
    sensor = "point" if adc == "point" else "average"
    res = update_parameters(data, SEED_UPDATED, sensor=sensor, leakage=False, timing_offset="fit")
    assert res.timing_offset_fitted and res.timing_offset_samples == pytest.approx(offset, abs=0.01)
    assert res.timing_offset_std < 0.01
    assert failed_checks(res) == []
    for name, true in (("k", 7282.0), ("ka", 10200.0), ("Da", 20.7)):
        assert res.values[name] == pytest.approx(true, rel=0.005), name
    if offset:
        assert failed_checks(update_parameters(data, SEED_UPDATED, sensor=sensor, leakage=False))


def test_a_wrong_timing_convention_is_not_written():
    """Readings half a sample early with the avis convention assumed: the fit cannot explain
    the data, and the checks say so (the CLI refuses --write-config on them)."""
    data = _sampled_data(SEED_PRE_UPDATE, "integrating", -0.5, 0.0, 0.01, 3)
    res = update_parameters(data, SEED_UPDATED, leakage=False)
    assert failed_checks(res)


def test_a_right_fit_passes_its_checks():
    data = _sampled_data(SEED_PRE_UPDATE, "integrating", 0.0, 0.0, 0.01, 4)
    res = update_parameters(data, SEED_UPDATED, leakage=False)
    assert not res.kept_start and failed_checks(res) == []
    assert res.values["k"] == pytest.approx(7282.0, rel=0.01)


def test_too_short_recording_is_refused_with_the_reason():
    sim = simulate_table(SEED_PRE_UPDATE, 2.0, FS, seed=5, sensor_noise_rms=1e-3)
    frf = estimate_frf(sim["u"], sim["y"], FS)
    with pytest.raises(ValueError, match=r"too short.*Hz apart.*Record at least \d+ s"):
        update_parameters(frf, SEED_UPDATED)
