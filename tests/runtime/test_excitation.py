"""Excitation signals: level, band, independence of channels, fades."""
from __future__ import annotations

import numpy as np
import pytest

from avis.runtime.excitation import ExcitationPlayer, ExcitationSpec, build_signal

RATE = 2000.0


def _spectrum(x):
    X = np.fft.rfft(x, axis=0)
    return np.fft.rfftfreq(x.shape[0], 1 / RATE), np.abs(X) ** 2


@pytest.mark.parametrize("kind", ["random", "multisine"])
def test_periodic_signals_have_their_rms_and_no_power_outside_the_band(kind):
    spec = ExcitationSpec(kind=kind, channels=(1, 2, 4), level_N=0.7, f_lo_hz=5.0, f_hi_hz=80.0, period_s=2.0)
    x = build_signal(spec, RATE)
    assert np.allclose(x[:, [0, 1, 3]].std(axis=0), 0.7, rtol=1e-6) and np.all(x[:, 2] == 0)
    f, P = _spectrum(x[:, 0])
    out = (f < 5.0) | (f > 80.0)
    assert P[out].sum() < 1e-20 * P.sum() + 1e-18


def test_multisine_channels_are_uncorrelated_by_disjoint_bins():
    spec = ExcitationSpec(kind="multisine", channels=(1, 2, 3, 4), level_N=1.0, f_lo_hz=2.0, f_hi_hz=100.0, period_s=1.0)
    x = build_signal(spec, RATE)
    _, P = _spectrum(x)
    used = P > 1e-9 * P.max()
    assert np.all(used.sum(axis=1) <= 1)  # every frequency line belongs to one actuator at most
    c = np.corrcoef(x.T)
    assert np.abs(c[~np.eye(4, dtype=bool)]).max() < 1e-9


def test_sweep_has_its_amplitude_and_rising_frequency():
    spec = ExcitationSpec(kind="sweep", channels=(3,), level_N=2.0, f_lo_hz=2.0, f_hi_hz=50.0, duration_s=4.0)
    x = build_signal(spec, RATE)[:, 2]
    assert abs(np.abs(x).max() - 2.0) < 1e-3
    crossings = np.flatnonzero(np.diff(np.signbit(x)))
    gaps = np.diff(crossings)
    assert gaps[:5].mean() > 10 * gaps[-5:].mean()


def test_player_fades_in_and_out_and_stops_after_duration():
    spec = ExcitationSpec(kind="random", channels=(1,), level_N=1.0, duration_s=0.5, period_s=1.0, fade_s=0.02)
    p = ExcitationPlayer(spec, RATE)
    vals = []
    while not p.done and len(vals) < 5000:
        vals.append(p.next()[0])
    vals = np.array(vals)
    assert p.done and 990 <= len(vals) <= 1001
    steps = np.abs(np.diff(np.concatenate([[0.0], vals, [0.0]])))
    # no step at start or stop: the fades make the first and last steps tiny
    assert steps[0] < 0.1 and steps[-1] < 0.1 and np.abs(vals[:5]).max() < 0.5
    assert np.all(p.next() == 0.0)


def test_player_stop_fades_out():
    p = ExcitationPlayer(ExcitationSpec(kind="multisine", channels=(2,), level_N=1.0, period_s=1.0), RATE)
    for _ in range(300):
        p.next()
    p.stop()
    n = 0
    while not p.done:
        p.next()
        n += 1
    assert n <= 41


@pytest.mark.parametrize("kw,needle", [
    (dict(channels=(0,)), "channels"), (dict(channels=(1, 1)), "channels"), (dict(kind="noise"), "kind"),
    (dict(f_lo_hz=100.0, f_hi_hz=10.0), "below"), (dict(level_N=0.0), "level_N"), (dict(duration_s=-1.0), "duration"),
])
def test_bad_specs_are_refused(kw, needle):
    with pytest.raises(ValueError, match=needle):
        ExcitationSpec(**kw)


def test_band_above_nyquist_is_refused():
    with pytest.raises(ValueError, match="Nyquist"):
        build_signal(ExcitationSpec(f_hi_hz=1500.0), RATE)
