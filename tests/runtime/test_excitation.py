"""Excitation signals: level, band, orthogonality, no repetition, fades, refusals, and that every
kind identifies the 4 x 4 FRF of the simulated table."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avis.config import load_payload
from avis.drivers.sim import SimSettings
from avis.drivers.sim.plant import SimulatedPlant
from avis.recording import Recording, standard_columns
from avis.runtime.excitation import (HADAMARD, KINDS, ExcitationPlayer, ExcitationSpec, build_excitation,
                                     build_signal)
from avis.tools.identification.context import frf_for_recording
from avis.tools.identification.updating import table_frf

RATE = 2000.0


def _spectrum(x):
    X = np.fft.rfft(x, axis=0)
    return np.fft.rfftfreq(x.shape[0], 1 / RATE), np.abs(X) ** 2


def _play(spec, n=None):
    p = ExcitationPlayer(spec, RATE)
    p.start_tick = 0
    out = []
    while not p.done and (n is None or len(out) < n):
        out.append(p.next().copy())
    return p, np.array(out)


@pytest.mark.parametrize("kind", ["random", "multisine"])
def test_signals_have_their_rms_and_no_power_outside_the_band(kind):
    spec = ExcitationSpec(kind=kind, channels=(1, 2, 4), level_N=0.7, f_lo_hz=5.0, f_hi_hz=80.0, period_s=2.0,
                          identify=False)
    x = build_signal(spec, RATE)
    assert np.allclose(x[:, [0, 1, 3]].std(axis=0), 0.7, rtol=1e-6) and np.all(x[:, 2] == 0)
    f, P = _spectrum(x[:, 0])
    out = (f < 5.0) | (f > 80.0)
    assert P[out].sum() < 1e-20 * P.sum() + 1e-18


def test_multisine_blocks_are_orthogonal_at_every_line():
    spec = ExcitationSpec(kind="multisine", level_N=1.0, f_lo_hz=2.0, f_hi_hz=100.0, period_s=4.0,
                          periods_per_block=3)
    p, x = _play(spec)
    P = p.plan()["period_samples"]
    assert P == 8000 and x.shape[0] == 4 * 3 * P + p.plan()["fade_samples"]
    bins = np.arange(8, 401)  # 2..100 Hz at 0.25 Hz
    # second period of each block (steady): the 4 x 4 matrix of spectra [inputs x blocks]
    U = np.stack([np.fft.rfft(x[(3 * b + 1) * P:(3 * b + 2) * P], axis=0)[bins] for b in range(4)], axis=-1)
    gram = U @ np.swapaxes(U, 1, 2).conj()
    off = gram[:, ~np.eye(4, dtype=bool)]
    assert np.abs(off).max() < 1e-9 * np.abs(gram[:, 0, 0]).min()
    assert np.allclose(np.linalg.cond(U), 1.0, atol=1e-6)  # every line equally well conditioned


def test_random_realisation_does_not_repeat_within_the_record():
    spec = ExcitationSpec(kind="random", duration_s=40.0, f_lo_hz=2.0, f_hi_hz=200.0)
    p, x = _play(spec)
    assert x.shape[0] == 80000 and p.plan()["span_samples"] == 80000 and p.plan()["repeats"] is False
    seg = 16384
    a, b = x[1000:1000 + seg], x[1000 + seg:1000 + 2 * seg]
    c = np.corrcoef(a[:, 0], b[:, 0])[0, 1]
    assert abs(c) < 0.05
    cc = np.corrcoef(x.T)
    assert np.abs(cc[~np.eye(4, dtype=bool)]).max() < 0.05  # independent per actuator


def test_sweep_is_periodic_with_hadamard_signs():
    spec = ExcitationSpec(kind="sweep", level_N=2.0, f_lo_hz=2.0, f_hi_hz=50.0, period_s=4.0, periods_per_block=3)
    p, x = _play(spec)
    P = 8000
    assert abs(np.abs(x).max() - 2.0) < 1e-3
    for b in range(4):
        blk = x[3 * b * P + P:3 * b * P + 2 * P]
        assert np.allclose(blk, x[P:2 * P] * (HADAMARD[b] * HADAMARD[0])[None, :])
    crossings = np.flatnonzero(np.diff(np.signbit(x[P:2 * P, 0])))
    gaps = np.diff(crossings)
    assert gaps[:5].mean() > 10 * gaps[-5:].mean()


def test_player_fades_in_and_out_and_stops_after_duration():
    spec = ExcitationSpec(kind="random", channels=(1,), level_N=1.0, duration_s=0.5, period_s=1.0, fade_s=0.02,
                          identify=False)
    p, vals = _play(spec, 5000)
    vals = vals[:, 0]
    assert p.done and 990 <= len(vals) <= 1001
    steps = np.abs(np.diff(np.concatenate([[0.0], vals, [0.0]])))
    assert steps[0] < 0.1 and steps[-1] < 0.1 and np.abs(vals[:5]).max() < 0.5
    assert np.all(p.next() == 0.0)


def test_player_stop_fades_out():
    p = ExcitationPlayer(ExcitationSpec(kind="multisine", channels=(2,), level_N=1.0, period_s=1.0, identify=False),
                         RATE)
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
    (dict(periods_per_block=0, identify=False), "periods_per_block"),
])
def test_bad_specs_are_refused(kw, needle):
    with pytest.raises(ValueError, match=needle):
        ExcitationSpec(**kw)


@pytest.mark.parametrize("kw,needle", [
    (dict(kind="random", channels=(1, 2, 3), duration_s=60.0), "all four actuators"),
    (dict(kind="random"), "repeats every 4 s"),  # the looped 4 s realisation the issue found
    (dict(kind="random", duration_s=10.0), "needs 16 s"),
    (dict(kind="multisine", period_s=1.0), "coarser than"),
    (dict(kind="sweep", period_s=4.0, periods_per_block=2), "two steady periods"),
    (dict(kind="multisine", duration_s=30.0), "shorter than the four blocks"),
])
def test_excitations_that_cannot_identify_are_refused_with_why(kw, needle):
    with pytest.raises(ValueError, match="cannot identify the 4 x 4 FRF") as info:
        ExcitationSpec(**kw)
    assert needle in str(info.value)
    ExcitationSpec(**kw, identify=False)  # allowed when the identification is not asked for


def test_band_above_nyquist_is_refused():
    with pytest.raises(ValueError, match="Nyquist"):
        build_signal(ExcitationSpec(f_hi_hz=1500.0, duration_s=60.0), RATE)


@settings(max_examples=25, deadline=None)
@given(kind=st.sampled_from(KINDS), period=st.sampled_from([4.0, 5.0, 8.0]), ppb=st.integers(3, 5),
       seed=st.integers(0, 2**32 - 1))
def test_any_accepted_identifying_spec_plays_to_its_plan(kind, period, ppb, seed):
    spec = ExcitationSpec(kind=kind, period_s=period, periods_per_block=ppb, seed=seed, duration_s=
                          None if kind != "random" else 20.0, f_lo_hz=2.0, f_hi_hz=150.0)
    sig = build_excitation(spec, RATE)
    plan = ExcitationPlayer(spec, RATE).plan()
    assert plan["duration_samples"] is not None  # an identifying excitation always ends
    assert np.all(np.isfinite(sig.base)) and plan["lines"]["first_hz"] >= 2.0 and plan["lines"]["last_hz"] <= 150.0
    if kind != "random":
        assert plan["block_samples"] * plan["blocks"] + plan["fade_samples"] == plan["duration_samples"]


def _record(spec: ExcitationSpec, seed: int = 3) -> Recording:
    """Play ``spec`` open loop into the simulated table (floor moving, sensor noise) as the
    runtime records it: row k holds the reading before force k acts."""
    cfg = load_payload()
    player, e = _play(spec)
    plant = SimulatedPlant(cfg, RATE, SimSettings.from_config(cfg), seed=seed)
    y, b = plant.run(e)
    t = np.arange(e.shape[0]) / RATE
    data = np.column_stack([t, e, y, b, e])
    meta = {"mode": "open_loop", "excitation_plan": player.plan(), "start_tick": 0}
    return Recording("mem.csv", RATE, tuple(standard_columns(("u", "y", "b", "e"))), data, meta)


@pytest.mark.parametrize("kind,kw", [
    ("random", dict(duration_s=64.0)),
    ("multisine", dict(period_s=4.0, periods_per_block=4)),
    ("sweep", dict(period_s=4.0, periods_per_block=4)),
])
def test_every_kind_identifies_the_4x4_frf(kind, kw):
    spec = ExcitationSpec(kind=kind, level_N=1.0, f_lo_hz=2.0, f_hi_hz=150.0, seed=7, **kw)
    frf = frf_for_recording(_record(spec))
    assert frf.H.shape[1:] == (4, 4)
    sel = (frf.freqs_hz >= 3.0) & (frf.freqs_hz <= 100.0)
    H = frf.H[sel]
    model = table_frf(load_payload().table, frf.freqs_hz[sel], "actuator_accel", RATE)
    # every one of the 16 FRFs, not only the diagonal, within a few percent of the physics
    err = np.abs(H - model) / np.abs(model).max(axis=0)[None]
    assert np.median(err) < 0.02, (kind, np.median(err))
    assert frf.line_spectrum == (kind != "random")
    # the estimator's own uncertainty describes its error: E|H - H_true|^2 = H_std^2
    z = np.abs(H - model) / frf.H_std[sel]
    assert 0.85 < np.sqrt(np.mean(z**2)) < 1.2, (kind, np.sqrt(np.mean(z**2)))
