"""Channel skew in the simulator: a channel read later than the others, exact in the time domain.

Two checks from different code paths: the impulse run's spectrum against the truth FRF (the
sampled-data response with the channel's extra delay), and time invariance (a channel read
d samples late reads what an unskewed plant with d samples of transport delay on the forces
reads, floor and noise off).
"""
import numpy as np
import pytest

from avis.config import load_payload
from avis.drivers.sim.plant import SimulatedPlant
from avis.drivers.sim.settings import (ChannelSkew, CubicStiffness, FloorSettings, SamplingOffset, SimSettings,
                                       TimeDelay)

CFG = load_payload()
RATE = 2000.0


def _quiet(*effects, adc="integrating"):
    return SimSettings(effects=effects, floor=FloorSettings(kind="none"), noise_m_per_s2_rms=0.0, quantize=False,
                       adc=adc)


def _run(settings, n=4000, seed=3):
    u = np.random.default_rng(seed).standard_normal((n, 4))
    return SimulatedPlant(CFG, RATE, settings, seed=0).run(u)[0]


@pytest.mark.parametrize("adc", ["integrating", "point"])
@pytest.mark.parametrize("d", [0.25, 0.5, 1.0, 2.75])
def test_a_skewed_channel_reads_what_a_delayed_plant_reads(adc, d):
    y = _run(_quiet(ChannelSkew(3, d), adc=adc))
    ref = _run(_quiet(adc=adc))
    late = _run(_quiet(TimeDelay(d / RATE), adc=adc))
    assert np.allclose(y[:, 2], late[:, 2], rtol=0, atol=1e-12 * np.abs(late).max())
    # The others untouched (to rounding: the unskewed plant takes the compiled step).
    assert np.allclose(np.delete(y, 2, axis=1), np.delete(ref, 2, axis=1), rtol=0, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("adc", ["integrating", "point"])
def test_a_multiplexer_on_top_of_a_common_offset_matches_the_truth_frf(adc):
    s = _quiet(SamplingOffset(0.4), ChannelSkew(2, 0.25), ChannelSkew(3, 0.5), ChannelSkew(4, 0.75), adc=adc)
    n = 2**15
    u = np.zeros((n, 4))
    u[0, 1] = 1.0
    p = SimulatedPlant(CFG, RATE, s, seed=0)
    y, _ = p.run(u)
    f = np.fft.rfftfreq(n, 1 / RATE)[1:]
    Y = np.fft.rfft(y, axis=0)[1:]
    sel = (f > 3) & (f < 950)
    H = p.frf(f[sel])[:, :4, 1]
    assert np.abs(Y[sel] - H).max() / np.abs(H).max() < 1e-6
    # and the skew is there: channel 4's row differs from channel 1's delay by 0.75 samples
    H0 = SimulatedPlant(CFG, RATE, _quiet(SamplingOffset(0.4), adc=adc), seed=0).frf(f[sel])[:, :4, 1]
    assert np.array_equal(H[:, 0], H0[:, 0]) and not np.allclose(H[:, 3], H0[:, 3])


def test_the_truth_names_the_skew_in_the_contract_shape():
    tr = SimulatedPlant(CFG, RATE, _quiet(ChannelSkew(3, 0.5)), seed=0).truth()
    assert {"effect": "sampling_offset", "channel": 3, "parameters": {"offset_samples": 0.5}} in tr["effects"]


def test_what_the_step_cannot_do_is_refused():
    with pytest.raises(ValueError, match="later than the others, not earlier"):
        SimulatedPlant(CFG, RATE, _quiet(ChannelSkew(1, -0.25)))
    with pytest.raises(ValueError, match="not simulated with the sub-stepped"):
        SimulatedPlant(CFG, RATE, _quiet(ChannelSkew(1, 0.25), CubicStiffness(1e10)))
