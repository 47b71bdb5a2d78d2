"""The measurement chain on the sampled FRF (avis.plant.measurement)."""
import numpy as np
import pytest
import scipy.signal

from avis.plant import SEED_UPDATED, state_space
from avis.plant.measurement import (MeasurementChain, butterworth_poles, chain_frf, lowpass_group_delay_s,
                                    lowpass_response)
from avis.plant.sampled import sampled_frf

FS = 2000.0
F = np.linspace(1.0, 950.0, 200)


def _table():
    ss = state_space(SEED_UPDATED)
    C, D = ss.output("actuator_accel")
    return ss.A, ss.B_u, C, D[:, :4]


@pytest.mark.parametrize("adc", ["integrating", "point"])
@pytest.mark.parametrize("offset", [-0.5, 0.0, 0.4, 2.0, 5.0])
@pytest.mark.parametrize("order", [2, 3, 6, 8])
def test_lowpass_by_partial_fractions_equals_filter_states_on_every_output(adc, offset, order):
    """The exact evaluation without filter states against the brute force with them (the filter
    acting on the continuous signal, images above Nyquist included)."""
    A, B, C, D = _table()
    H = chain_frf(A, B, C, D, F, FS, MeasurementChain(adc, offset, 700.0, order))
    # The normalised prototype's realisation, scaled in time (well conditioned at any order).
    b, a = scipy.signal.butter(order, 1.0, analog=True)
    Af, Bf, Cf, _ = scipy.signal.tf2ss(b, a)
    wc = 2 * np.pi * 700.0
    Af, Bf = Af * wc, Bf * wc
    n, nf = A.shape[0], Af.shape[0]
    Ab = np.zeros((n + 4 * nf, n + 4 * nf))
    Bb = np.zeros((n + 4 * nf, 4))
    Cb = np.zeros((4, n + 4 * nf))
    Ab[:n, :n], Bb[:n] = A, B
    for i in range(4):
        sl = slice(n + i * nf, n + (i + 1) * nf)
        Ab[sl, sl], Ab[sl, :n], Bb[sl], Cb[i, sl] = Af, Bf @ C[i:i + 1], Bf @ D[i:i + 1], Cf[0]
    ref = sampled_frf(Ab, Bb, Cb, np.zeros((4, 4)), F, FS, delay_s=offset / FS, adc=adc)
    np.testing.assert_allclose(H, ref, rtol=1e-8, atol=1e-9 * np.abs(ref).max())


def test_offset_is_a_delay_and_no_filter_is_the_plain_response():
    A, B, C, D = _table()
    for off in (-0.5, 0.0, 3.25):
        np.testing.assert_allclose(chain_frf(A, B, C, D, F, FS, MeasurementChain("point", off)),
                                   sampled_frf(A, B, C, D, F, FS, delay_s=off / FS, adc="point"), rtol=1e-12)


@pytest.mark.parametrize("order", range(2, 9))
def test_residue_form_is_the_butterworth_of_scipy(order):
    f = np.geomspace(1.0, 5000.0, 60)
    z, p, k = scipy.signal.butter(order, 2 * np.pi * 700.0, analog=True, output="zpk")
    _, ref = scipy.signal.freqs_zpk(z, p, k, 2 * np.pi * f)
    np.testing.assert_allclose(lowpass_response(700.0, order, f), ref, rtol=1e-9, atol=1e-12)


def test_butterworth_response_group_delay_and_residues():
    f = np.array([1.0, 700.0, 7000.0])
    L = lowpass_response(700.0, 4, f)
    assert abs(L[0]) == pytest.approx(1.0, abs=1e-9)
    assert abs(L[1]) == pytest.approx(2 ** -0.5, rel=1e-9)  # -3 dB at the corner
    assert abs(L[2]) == pytest.approx(1e-4, rel=1e-2)  # 80 dB/decade
    p, r = butterworth_poles(700.0, 4)
    assert np.sum(-r / p).real == pytest.approx(1.0)  # L(0) = 1
    # Group delay at low frequency: -dphi/dw of the response.
    w = 2 * np.pi * np.array([0.5, 1.0])
    ph = np.unwrap(np.angle(lowpass_response(700.0, 4, w / (2 * np.pi))))
    assert -(ph[1] - ph[0]) / (w[1] - w[0]) == pytest.approx(lowpass_group_delay_s(700.0, 4), rel=1e-4)


def test_chain_validation():
    with pytest.raises(ValueError, match="adc"):
        MeasurementChain("sigma-delta")
    with pytest.raises(ValueError, match="order"):
        MeasurementChain(lowpass_hz=700.0)
    with pytest.raises(ValueError, match="lowpass_order"):
        MeasurementChain(lowpass_hz=700.0, lowpass_order=1)  # first order is actuator_lag's
    with pytest.raises(ValueError, match="finite"):
        MeasurementChain(offset_samples=float("nan"))
