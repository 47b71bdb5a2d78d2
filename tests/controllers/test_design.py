"""Designs for every payload: the acceptance targets on the sampled loop (ZOH + one-sample delay)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from avis.config import list_payloads, load_payload
from avis.controllers import DesignError, LqgSpec, design_controllers
from avis.controllers.design import design_all
from avis.controllers.sampled import discrete_plant
from avis.controllers.spec import ControllerSpecs, check_specs, specs_from_config
from avis.controllers.state_feedback import design_lqg, design_observer, structure
from avis.plant import state_space
from avis.cli.common import to_jsonable

RATE = 2000.0


@pytest.fixture(scope="module")
def cfg():
    return load_payload(None)


@pytest.fixture(scope="module")
def designs(cfg):
    return design_controllers(cfg, rate_hz=RATE)


def test_default_payload_passes_every_check(designs):
    assert designs.names == ("loop_shaping", "pole_placement", "lqg", "hinf")
    assert designs.ok, designs.report


def test_passive_reference_is_the_seed_resonance(designs):
    a = designs["loop_shaping"].analysis
    assert 22.0 < float(20 * np.log10(np.abs(a.passive).max())) < 24.0   # issue: passive about +23 dB
    assert 8.5 < a.freqs_hz[np.argmax(np.abs(a.passive))] < 9.6          # heave, seed-notes item 4


def test_loop_shaping_targets(designs):
    a = designs["loop_shaping"].analysis
    assert a.stable
    assert a.peak_db <= 3.0
    for f in (30.0, 100.0):
        assert a.at_db(f) <= a.passive_at_db(f) + 1.0
    for m in a.loop_at_a_time + a.diagonal:
        assert m.gain_margin_db >= 6.0
        assert m.phase_margin_deg >= 35.0
    # The four loops of the symmetric seed table are the same loop.
    gms = [m.gain_margin_db for m in a.loop_at_a_time]
    assert max(gms) - min(gms) < 1e-6


def test_loop_shaping_is_realized_as_second_order_sections(designs):
    ls = designs["loop_shaping"].details
    for sos, Kd in zip(ls.sos, ls.discrete):
        assert sos.shape[1] == 6
        z = np.exp(2j * np.pi * np.array([1.0, 15.0, 200.0]) / RATE)
        from scipy import signal
        _, h = signal.sosfreqz(sos, worN=2 * np.pi * np.array([1.0, 15.0, 200.0]) / RATE)
        np.testing.assert_allclose(h, [complex(Kd(zi)) for zi in z], rtol=1e-8)


def test_observer_pole_placement_is_stable_below_passive(designs):
    a = designs["pole_placement"].analysis
    assert a.stable and a.peak_db < float(20 * np.log10(np.abs(a.passive).max()))


def test_lqg_peak_and_margins(designs):
    a = designs["lqg"].analysis
    assert a.stable and a.peak_db <= 6.0
    assert min(m.gain_margin_db for m in a.loop_at_a_time) >= 6.0
    assert min(m.phase_margin_deg for m in a.loop_at_a_time) >= 35.0


def test_lqg_needs_the_floor_in_its_model(cfg):
    """Without floor motion in the disturbance model the observer reads floor as table motion
    (untuned weights; the tuned ones put the floor model to even more use)."""
    specs = check_specs(ControllerSpecs(), RATE)
    p = cfg.table
    with_floor = design_all(p, specs, RATE)["lqg"].analysis.peak_db
    import dataclasses
    weak = specs.replace(lqg=dataclasses.replace(specs.lqg, floor_accel_noise_m_per_s2=1e-7,
                                                              adapt_weights=False))
    without = design_all(p, weak, RATE)["lqg"].analysis.peak_db
    assert with_floor <= 6.0 < without


def test_placed_poles_are_exact(cfg):
    p = cfg.table
    specs = specs_from_config(cfg, RATE)
    d = design_observer(p, specs.observer, RATE)
    got_c = np.sort_complex(np.linalg.eigvals(d.Ad - d.Bd @ d.Kx))
    got_o = np.sort_complex(np.linalg.eigvals(d.Ad - d.L @ d.C))
    np.testing.assert_allclose(got_c, np.sort_complex(d.controller_poles_z), atol=1e-10)
    np.testing.assert_allclose(got_o, np.sort_complex(d.observer_poles_z), atol=1e-10)
    # Seed 6.3.3: controller poles at one third of the observer poles, mapped by z = exp(sT).
    s_c, s_o = np.log(d.controller_poles_z) * RATE, np.log(d.observer_poles_z) * RATE
    np.testing.assert_allclose(np.sort_complex(s_c * 3), np.sort_complex(s_o), rtol=1e-9)


def test_closed_loop_poles_are_the_designed_ones(designs):
    """Separation: the sampled loop's poles are eig(A-BK), eig(A-LC) and zeros.

    Loop state: plant (6), the force held by the amplifiers (4), controller (6 + its copy of
    the held force, 4). The delay and the copy's difference from it each give four poles at 0.
    """
    d = designs["pole_placement"].details
    want = np.concatenate([d.controller_poles_z, d.observer_poles_z, np.zeros(8)])
    got = designs["pole_placement"].analysis.closed_loop_poles
    assert len(got) == len(want)
    for w in want:
        assert np.min(np.abs(got - w)) < 1e-6


def test_zoh_plant_poles_map_as_exp_sT(cfg):
    p = cfg.table
    s = np.linalg.eigvals(state_space(p).A)
    z = np.linalg.eigvals(discrete_plant(p, RATE).Ad)
    np.testing.assert_allclose(np.sort_complex(z), np.sort_complex(np.exp(s / RATE)), rtol=1e-10)


def test_controllability_and_observability_numbers(cfg, designs):
    st = designs["pole_placement"].details.structure
    assert st.controllability_rank == 6 and st.observability_rank == 6
    assert st.rank_B == 3 and st.rank_C == 3
    assert st.controllability_min_sv > 0 and st.observability_min_sv > 0
    # Continuous eqs. (40)-(41): [B AB] already has full rank, as the seed says.
    ss = state_space(cfg.table)
    assert np.linalg.matrix_rank(np.hstack([ss.B_u, ss.A @ ss.B_u])) == 6
    # A heave-only sensor set cannot see the tilts: the numbers say so.
    C, _ = ss.output("generalized_accel")
    weak = structure(ss.A, ss.B_u, C[:1])
    assert weak.observability_rank < 6


@pytest.mark.parametrize("path", list_payloads(), ids=lambda p: p.stem)
def test_every_payload_gets_stable_designs(path):
    ds = design_controllers(load_payload(path), rate_hz=RATE)
    for name in ds.names:
        assert ds[name].analysis.stable, (path.name, name, ds[name].failures)
    assert ds.ok, ds.report


@pytest.mark.parametrize("lost", range(4))
def test_designs_without_one_sensor(cfg, lost):
    mask = np.ones(4, dtype=bool)
    mask[lost] = False
    ds = design_controllers(cfg, rate_hz=RATE, sensor_mask=mask)
    for name in ds.names:
        d = ds[name]
        assert d.analysis.stable, (name, d.failures)
        ctrl = ds.make(name) if d.ok else None
        if ctrl is not None:
            assert not ctrl.sensor_mask[lost]
            np.testing.assert_array_equal(ctrl.B[:, lost], 0.0)
            np.testing.assert_array_equal(ctrl.D[:, lost], 0.0)


def test_report_is_json(designs):
    text = json.dumps(designs.report, allow_nan=False)  # plain types, no conversion needed
    assert to_jsonable(designs.report) == designs.report
    back = json.loads(text)
    ls = back["designs"]["loop_shaping"]
    assert ls["ok"] and ls["transmissibility"]["peak_db"] <= 3.0
    assert len(ls["loop_at_a_time"]) == 4 and "closed_loop_poles" in ls


def test_failing_design_is_never_handed_out(cfg):
    """An over-aggressive loop shaping passes the spec but fails its margins: make refuses."""
    import dataclasses
    specs = specs_from_config(cfg, RATE)
    hot = specs.replace(loop_shaping=dataclasses.replace(specs.loop_shaping, bandwidth_hz=150.0,
                                                                      rolloff_hz=900.0, adapt_bandwidth=False))
    ds = design_all(cfg.table, hot, RATE)
    d = ds["loop_shaping"]
    assert not d.ok and d.failures
    with pytest.raises(DesignError) as exc:
        ds.make("loop_shaping")
    assert exc.value.key == "controllers.loop_shaping"
    assert not ds.ok and ds.report["designs"]["loop_shaping"]["failures"]


def test_lqg_estimator_is_the_kalman_filter(cfg):
    d = design_lqg(cfg.table, LqgSpec(), RATE, 1e-4)
    assert np.max(np.abs(np.linalg.eigvals(d.Ad - d.L @ d.C))) < 1.0
    assert np.max(np.abs(d.controller_poles_z)) < 1.0


def test_tustin_is_prewarped_at_the_crossover(designs):
    """Tustin with prewarping: the discrete controller equals K(s) exactly at the crossover."""
    ls = designs["loop_shaping"].details
    for K, Kd, fc in zip(ls.continuous, ls.discrete, ls.crossover_hz):
        w = 2 * np.pi * fc
        assert complex(Kd(np.exp(1j * w / RATE))) == pytest.approx(complex(K(1j * w)), rel=1e-9)
        # and the loop's crossover is where the spec put it: c * G_ii(inf) = 2 pi bandwidth
    assert ls.crossover_hz == pytest.approx(specs_from_config(load_payload(None), RATE).loop_shaping.bandwidth_hz)


def test_fragile_placement_is_refused():
    """A faster observer (20 Hz) on the off-centre payload loses its margins: never handed out."""
    import dataclasses

    cfg = load_payload(next(p for p in list_payloads() if p.stem == "offcentre_optics"))
    specs = specs_from_config(cfg, RATE)
    fast = specs.replace(observer=dataclasses.replace(specs.observer, observer_bandwidth_hz=20.0,
                                                                   observer_damping=0.5, adapt_bandwidth=False))
    ds = design_all(cfg.table, fast, RATE)
    d = ds["pole_placement"]
    assert d.analysis.stable and not d.ok
    assert any("gain margin" in f for f in d.failures)
    with pytest.raises(DesignError):
        ds.make("pole_placement")


@pytest.mark.parametrize("rate", [5000.0, pytest.param(50000.0, marks=pytest.mark.slow)])
def test_designs_at_other_loop_rates(cfg, rate):
    """Up to the runtime's 50 kHz limit, where A = exp(A_c T) is within 1e-3 of I."""
    ds = design_controllers(cfg, rate_hz=rate)
    assert ds.ok, {n: ds[n].failures for n in ds.names}
    st = ds["pole_placement"].details.structure
    assert st.observability_rank == 6 and st.observability_min_sv > 1e-3


@pytest.mark.parametrize("adapt", [True, False])
def test_loop_shaping_bandwidth_adapts_to_the_payload(cfg, adapt):
    """A centre of mass 60 mm off the centroid pushes 100 Hz over passive + 1 dB at 15 Hz;
    with adapt_bandwidth the design steps the bandwidth down until every check passes."""
    import dataclasses

    p = cfg.table.with_(com_x_m=0.06)
    specs = check_specs(ControllerSpecs(), RATE)   # the untuned structure: 15 Hz, no lead
    specs = specs.replace(loop_shaping=dataclasses.replace(specs.loop_shaping, adapt_bandwidth=adapt))
    d = design_all(p, specs, RATE)["loop_shaping"]
    if adapt:
        assert d.ok and d.notes and "bandwidth_hz changed from 15" in d.notes[0]
        assert d.details.bandwidth_hz < 15.0
        assert d.analysis.at_db(100.0) <= d.analysis.passive_at_db(100.0) + 1.0
    else:
        assert not d.ok and any("100 Hz" in f for f in d.failures)


def test_observer_and_lqg_adapt_to_a_heavy_off_centre_payload(cfg):
    """Three times the mass, centre of mass off by (30, 20) mm: at the requested observer radius
    a loop loses its gain margin; a nearby radius passes and the note says which."""
    sc = 3.0
    p = cfg.table.with_(mass_kg=cfg.table.mass_kg * sc, inertia_xx_kgm2=cfg.table.inertia_xx_kgm2 * sc,
                        inertia_yy_kgm2=cfg.table.inertia_yy_kgm2 * sc, com_x_m=0.03, com_y_m=0.02)
    ds = design_all(p, specs_from_config(cfg, RATE), RATE)
    d = ds["pole_placement"]
    assert d.ok and d.notes and "observer_bandwidth_hz changed from 12" in d.notes[0]
    assert "gain margin" in d.notes[0]
    assert all(ds[n].ok for n in ("loop_shaping", "pole_placement", "lqg"))
    # The H-infinity weights of the default payload are not made for a payload three times as heavy
    # and off centre: it stays stable but misses the all-loops disk margin (8.5 dB of 12), and says so.
    h = ds["hinf"]
    assert h.analysis.stable and not h.ok
    assert any(f.startswith("disk gain margin all loops") for f in h.failures)
