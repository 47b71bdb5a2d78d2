"""Floor feedforward (the ``+ff`` modes) in closed loop with the simulated plant, in lockstep,
judged from the runtime's own recording: issue 16's targets per payload, and the supervisor's
fallback to feedback only when a floor sensor fails.

The simulated plant has the sensor noise of the payload (on the floor sensors too), ADC
quantization, the amplifier saturation and its own timing (boxcar ADC, force from the tick it
is computed); the feedforward is designed with a 1 % calibration error on every floor sensor
(``controllers.feedforward.floor_sensor_gains``), so it cancels 1 % too little or too much.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from avis.config import load_payload
from avis.drivers.sim.settings import FloorSettings, SimSettings
from avis.runtime.session import join_session, read_session
from avis.tools.identification.energy import kinetic_energy_J
from avis.tools.identification.transmissibility import measure_transmissibility, select_segments

from conftest import CONFIG, lockstep

pytestmark = pytest.mark.hil
RATE = 2000.0
DT = 1 / RATE
#: The floor sensors' calibration as the feedforward believes it: 1 % off on each.
MISCALIBRATED = "[1.01, 0.99, 1.01, 0.99]"
#: Floor level of the measurement [m/s^2 rms, 1-200 Hz]: four times the payloads' 0.01, as a
#: shaker test would drive it, so that the plate's residual with feedforward (40-60 dB below
#: the floor) stays above the 1e-4 m/s^2 sensor noise over the floor band. Peak forces stay
#: well inside the 20 N limit (the floor's displacement is ~0.1 mm rms).
FLOOR_M_PER_S2_RMS = 0.04


def miscalibrated_payload(tmp: Path, name: str) -> Path:
    """The payload file with a 1 % floor-sensor calibration error in its feedforward section."""
    text = (CONFIG / f"{name}.yaml").read_text()
    head, sep, rest = text.partition("\ncontrollers:\n")
    assert sep, f"{name}.yaml has no controllers section"
    path = tmp / f"{name}.yaml"
    path.write_text(f"{head}{sep}  feedforward:\n    floor_sensor_gains: {MISCALIBRATED}\n{rest}")
    return path


@pytest.fixture(scope="module", params=["default", "heavy_instrument", "offcentre_optics"])
def measured(tmp_path_factory, request):
    name = request.param
    tmp = tmp_path_factory.mktemp(f"ff_{name}")
    cfg_path = miscalibrated_payload(tmp, name)
    cfg = load_payload(cfg_path)
    sim = SimSettings.from_config(cfg)
    sim = sim.with_(floor=FloorSettings(**{**sim.floor.__dict__, "level_m_per_s2_rms": FLOOR_M_PER_S2_RMS}))
    loop, _ = lockstep(tmp / "rec", config=cfg_path, sim_settings=sim)
    loop.run_for(45.0)
    loop.set_mode("loop_shaping")
    loop.run_for(60.0)
    loop.set_mode("loop_shaping+ff")
    loop.run_for(60.0)
    loop.recorder.close()
    assert loop.supervisor.fault is None and loop.supervisor.floor_failed is None
    assert loop.limiter.saturated_ticks == 0
    segs = read_session(tmp / "rec")
    seg = {m: select_segments(segs, lambda meta, m=m: meta["runtime_mode"] == m)
           for m in ("passive", "loop_shaping", "loop_shaping+ff")}
    kw = dict(nperseg=8192, skip_s=5.0, band_hz=(0.5, 450.0))
    curves = {m: measure_transmissibility(s, m, **kw) for m, s in seg.items()}
    noise = float(cfg.section("sensors")["noise_m_per_s2_rms"])
    ke = {m: kinetic_energy_J(s, cfg.table, (1.0, 100.0), skip_s=5.0, noise_m_per_s2_rms=noise)
          for m, s in seg.items()}
    return name, curves, ke


def test_feedforward_isolates_below_the_resonance(measured):
    """Transmissibility <= -10 dB on every line from 2 to 8 Hz, where feedback alone gives ~0 dB."""
    name, c, _ = measured
    ff, fb = c["loop_shaping+ff"], c["loop_shaping"]
    band = (ff.freqs_hz >= 2.0) & (ff.freqs_hz <= 8.0)
    worst = float(np.max(20 * np.log10(np.abs(ff.T[band]))))
    print(f"{name}: 2-8 Hz worst ff+fb {worst:.1f} dB, fb {np.max(20 * np.log10(np.abs(fb.T[band]))):.1f} dB")
    assert worst <= -10.0, (name, worst)


def test_feedforward_is_never_worse_than_feedback_alone(measured):
    """From 1 to 400 Hz the ff+fb curve lies on or below the feedback-only curve, compared in
    third-octave bands (mean |T|^2 over the band's lines, 0.5 dB tolerance).

    Bands, not lines: with feedforward the plate's residual is 40-60 dB below the floor, near
    the sensor noise above ~20 Hz (coherence 0.3-0.9), and single lines scatter by several dB.
    The band's mean |T|^2 is stable, and the noise can only raise it (the comparison is on the
    conservative side for the feedforward)."""
    name, c, _ = measured
    ff, fb = c["loop_shaping+ff"], c["loop_shaping"]
    f = ff.freqs_hz
    worse, n = [], 0
    centres = 2.0 ** (np.arange(0, 26) / 3.0)  # 1 Hz .. 322 Hz, upper edge 362 Hz
    for fc in centres:
        sel = (f >= fc * 2 ** (-1 / 6)) & (f < fc * 2 ** (1 / 6))
        if sel.sum() < 3:
            continue
        n += 1
        d = 10 * np.log10(np.mean(np.abs(ff.T[sel]) ** 2) / np.mean(np.abs(fb.T[sel]) ** 2))
        if d > 0.5:
            worse.append((round(float(fc), 1), round(float(d), 2)))
    print(f"{name}: ff+fb compared with fb in {n} third-octave bands up to {centres[-1]:.0f} Hz")
    assert n >= 20
    assert not worse, (name, worse)


def test_plate_kinetic_energy_is_20_db_below_passive(measured):
    """Plate kinetic energy 1-100 Hz with ff + fb at least 20 dB below the passive table's, and the
    estimate well above the sensor-noise floor (the reduction is measured, not noise-limited)."""
    name, _, ke = measured
    red = 10 * np.log10(ke["passive"].energy_J / ke["loop_shaping+ff"].energy_J)
    red_fb = 10 * np.log10(ke["passive"].energy_J / ke["loop_shaping"].energy_J)
    print(f"{name}: KE 1-100 Hz below passive: fb {red_fb:.1f} dB, ff+fb {red:.1f} dB "
          f"(noise floor {10 * np.log10(ke['passive'].energy_J / ke['loop_shaping+ff'].noise_floor_J):.1f} dB)")
    assert red >= 20.0, (name, red)
    assert ke["loop_shaping+ff"].energy_J > 3 * ke["loop_shaping+ff"].noise_floor_J


# ------------------------------------------------------------------ fallback to feedback only


@pytest.mark.parametrize("kind", ["nan", "freeze", "dropout", "stale", "range"])
def test_failed_floor_sensor_drops_to_feedback_only_bumplessly(tmp_path, kind):
    """A floor sensor fails while loop_shaping+ff runs: no fault, the mode becomes loop_shaping
    within the freeze-detection time, the reason is in the events and the status, and the
    forces carry on without a step: no per-tick change after the failure larger than the
    largest the same loop made in the second before it."""
    loop, drv = lockstep(tmp_path)
    loop.run_for(1.0)
    loop.set_mode("loop_shaping+ff")
    loop.run_for(1.0)
    # the filter started with the loop; its force waits until its start transient has decayed
    warm = loop.status()["feedforward"]["warming_up_s"]
    settle = loop.bundle.feedforward["model"].settle_s  # 11.4 s at the 0.1 Hz corners
    assert warm == pytest.approx(settle - 2.0, abs=0.01) and warm > 5.0
    assert loop.status()["feedforward"]["applied_share"] == 0.0
    loop.run_for(warm + 2.0)
    assert loop.status()["feedforward"]["applied_share"] == 1.0
    fail_tick = loop.tick + 37
    drv.inject_fault(kind, channel=2, at_s=fail_tick * DT, sensor="floor")
    loop.run_for(3.0)
    assert loop.supervisor.fault is None
    assert loop.mode == "loop_shaping"
    st = loop.status()
    why = "stopped updating" if kind == "stale" else "floor sensor 2"
    assert why in st["feedforward"]["floor_failed"], st["feedforward"]
    assert st["feedforward"]["running"] is False and st["feedforward"]["applied_share"] == 0.0
    ev = [e for e in loop.events if e["kind"] == "floor-lost"]
    assert len(ev) == 1 and fail_tick <= ev[0]["tick"] <= fail_tick + loop.bundle.supervisor.freeze_ticks
    assert "loop_shaping+ff -> loop_shaping" in ev[0]["message"]
    # a +ff mode is refused until the floor is repaired and the fault reset
    fut = loop.set_mode("lqg+ff")
    loop.run(max_ticks=1)  # lockstep: the request runs at the next tick boundary
    with pytest.raises(Exception, match="floor sensors not usable"):
        fut.result(timeout=1)
    loop.recorder.close()
    _, cols = join_session(read_session(tmp_path))
    u = np.column_stack([cols[f"u{i}"] for i in range(1, 5)])
    jumps = np.abs(np.diff(u, axis=0)).max(axis=1)
    before = jumps[fail_tick - 2000:fail_tick - 1].max()
    after = jumps[fail_tick - 1:fail_tick + 4000].max()
    assert after <= before, (kind, after, before)
    # and once faded out, the forces are those of feedback alone: bounded, no drift
    assert np.abs(u[-2000:]).max() < np.abs(u[fail_tick - 4000:fail_tick]).max() + 0.5


def test_floor_failure_in_feedback_mode_only_disables_the_ff_modes(tmp_path):
    loop, drv = lockstep(tmp_path, record=False)
    loop.set_mode("loop_shaping")
    loop.run_for(1.0)
    drv.inject_fault("nan", channel=4, sensor="floor")
    loop.run_for(0.5)
    assert loop.supervisor.fault is None and loop.mode == "loop_shaping"
    assert "floor sensor 4 reads nan" in loop.supervisor.floor_failed
    assert [e["kind"] for e in loop.events].count("floor-lost") == 1


# ------------------------------------------------------------------ adaptive (loop_shaping+fxlms)


@pytest.mark.parametrize("name", ["default", "heavy_instrument", "offcentre_optics"])
def test_adaptive_feedforward_converges_from_zero_within_60_s(tmp_path, name):
    """loop_shaping+fxlms learns the cancelling gains from zero weights: 60 s after the mode
    starts the heave stiffness gain is within 10 % of the model's and the damping gain's error
    makes under 10 % of the stiffness force at 8 Hz (it is weakly excited), and the
    transmissibility measured over the 40-60 s after the start is <= -10 dB from 2 to 8 Hz."""
    path = tmp_path / "rec"
    loop, _ = lockstep(path, config=CONFIG / f"{name}.yaml")
    loop.set_mode("loop_shaping")
    loop.run_for(30.0)
    fut = loop.set_mode("loop_shaping+fxlms")
    loop.run_for(60.0)
    assert fut.result(timeout=1)["mode"] == "loop_shaping+fxlms"
    loop.recorder.close()
    assert loop.supervisor.fault is None and loop.mode == "loop_shaping+fxlms"
    fx = loop.bundle.feedforward["fxlms"]
    w, ideal = fx.weights, fx.model_weights
    print(f"{name}: heave weights after 60 s {w[0].round(1).tolist()} (model {ideal[0].round(1).tolist()})")
    assert abs(w[0, 0] / ideal[0, 0] - 1) < 0.10
    # The damping weight is weakly determined: at 8 Hz, the top of the band, its force is c w
    # against the stiffness's k, and the 0.1 Hz prefilter's phase lead (10 deg at 2 Hz) can be
    # traded against it (learnt -12 to -52 against the model's -80 N s/m, with the same 2-8 Hz
    # figure as the model feedforward). What matters is that its error stays a small part of
    # the cancelling force over the band: below 10 % of the stiffness's at 8 Hz (-20 dB).
    assert abs(w[0, 1] - ideal[0, 1]) * 2 * np.pi * 8.0 < 0.1 * abs(ideal[0, 0])
    segs = select_segments(read_session(path), lambda m: m["runtime_mode"] == "loop_shaping+fxlms")
    late = measure_transmissibility(segs, "fxlms", nperseg=8192, skip_s=40.0)
    assert 19.0 < late.seconds <= 20.0
    band = (late.freqs_hz >= 2.0) & (late.freqs_hz <= 8.0)
    worst = float(np.max(20 * np.log10(np.abs(late.T[band]))))
    print(f"{name}: 2-8 Hz worst over 40-60 s: {worst:.1f} dB")
    assert worst <= -10.0
