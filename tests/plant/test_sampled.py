"""The one sampled-data response (avis.plant.sampled) against closed forms and its own algebra."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.plant import SEED_UPDATED, state_space
from avis.plant.sampled import sampled_frf, split_delay

FS = 2000.0
F = np.linspace(1.0, 950.0, 120)


def _table():
    ss = state_space(SEED_UPDATED)
    C, D = ss.output("actuator_accel")
    return ss.A, ss.B_u, C, D[:, :4]


def test_first_order_point_and_integrating_closed_forms():
    """x' = -a x + u, y = x: ZOH + point sampling is (1 - e^-aT) / a / (z - e^-aT); the integrating
    reading is the mean of x over the interval just ended."""
    a, T = 150.0, 1 / FS
    A, B, C, D = np.array([[-a]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[0.0]])
    z = np.exp(2j * np.pi * F * T)
    e = np.exp(-a * T)
    point = (1 - e) / a / (z - e)
    np.testing.assert_allclose(sampled_frf(A, B, C, D, F, FS, adc="point")[:, 0, 0], point, rtol=1e-10)
    # mean over [t_k-1, t_k] of x: (x[k-1] (1-e)/a + u[k-1] (T - (1-e)/a) / a) / T
    g1 = (1 - e) / a
    integ = (g1 * point / z + (T - g1) / a / z) / T
    np.testing.assert_allclose(sampled_frf(A, B, C, D, F, FS, adc="integrating")[:, 0, 0], integ, rtol=1e-10)


@settings(max_examples=25, deadline=None)
@given(st.floats(-0.99, 6.0), st.integers(-1, 3), st.sampled_from(["point", "integrating"]))
def test_a_whole_sample_more_delay_is_one_z_inverse(delay_samples, extra, adc):
    A, B, C, D = _table()
    T = 1 / FS
    H0 = sampled_frf(A, B, C, D, F, FS, delay_s=delay_samples * T, adc=adc)
    H1 = sampled_frf(A, B, C, D, F, FS, delay_s=(delay_samples + extra) * T, adc=adc)
    z = np.exp(2j * np.pi * F * T)
    np.testing.assert_allclose(H1, H0 * z[:, None, None] ** (-extra), rtol=1e-7, atol=1e-10 * np.abs(H0).max())


def test_integrating_adc_is_the_continuous_response_one_sample_late_at_low_frequency():
    A, B, C, D = _table()
    f = np.array([0.5, 2.0, 5.0])
    from avis.plant import force_response

    G = force_response(SEED_UPDATED, f) * np.exp(-2j * np.pi * f / FS)[:, None, None]
    np.testing.assert_allclose(sampled_frf(A, B, C, D, f, FS), G, rtol=1e-4, atol=1e-4 * np.abs(G).max())


def test_split_delay_and_errors():
    assert split_delay(2.5e-3, 1e-3) == (2, pytest.approx(5e-4))
    n, frac = split_delay(-0.4e-3, 1e-3)
    assert n == -1 and frac == pytest.approx(0.6e-3)
    A, B, C, D = _table()
    with pytest.raises(ValueError, match="adc"):
        sampled_frf(A, B, C, D, F, FS, adc="sigma-delta")
    with pytest.raises(ValueError, match="hold"):
        sampled_frf(A, B, C, D, F, FS, hold="cubic")
    with pytest.raises(ValueError, match="first-order-hold"):
        sampled_frf(A, B, C, D, F, FS, hold="foh", delay_s=1e-4)
