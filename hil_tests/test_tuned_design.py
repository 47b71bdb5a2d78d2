"""The tuned loop shaping and LQG of the default payload (controllers/tuning.py and
tuning_lqg.py, written into config/default.yaml) in closed loop with the simulated plant, in lockstep, measured from the
runtime's own recording: the curve the analysis predicted, and issue 16's targets.

The simulated plant has its own timing (boxcar ADC, force held from the tick it is computed),
sensor noise and ADC quantization, the runtime's supervisor and limiter: none of that is in the
sampled-loop analysis the tuner worked on.
"""
from __future__ import annotations

import numpy as np
import pytest

from avis.config import load_payload
from avis.controllers import design_controllers
from avis.controllers.sampled import analyze_loop
from avis.runtime.session import read_session
from avis.tools.identification.transmissibility import measure_transmissibility, select_segments

from conftest import lockstep

pytestmark = pytest.mark.hil
RATE = 2000.0


#: Mean offset of the measured curve below the prediction allowed, per design (see the test).
OFFSET_DB = {"loop_shaping": 0.6, "lqg": 2.5}


@pytest.fixture(scope="module", params=["loop_shaping", "lqg"])
def measured(tmp_path_factory, request):
    mode = request.param
    tmp = tmp_path_factory.mktemp(f"tuned_{mode}")
    loop, _ = lockstep(tmp)
    loop.run_for(70.0)
    loop.set_mode(mode)
    loop.run_for(70.0)
    loop.recorder.close()
    assert loop.supervisor.fault is None
    segs = read_session(tmp)
    pas = select_segments(segs, lambda m: m["runtime_mode"] == "passive")
    act = select_segments(segs, lambda m: m["runtime_mode"] == mode)
    # 0.12 Hz lines to resolve the passive resonance; 0.5 Hz lines (more averages) for the curve
    passive = measure_transmissibility(pas, "passive", nperseg=16384, skip_s=5.0)
    fine = measure_transmissibility(act, "tuned", nperseg=16384, skip_s=5.0)
    active = measure_transmissibility(act, "tuned", nperseg=4096, skip_s=5.0)
    cfg = load_payload(None)
    d = design_controllers(cfg, RATE)[mode]
    pred = analyze_loop(cfg.table, RATE, d.A, d.B, d.C, d.D, freqs_hz=active.freqs_hz[1:])
    return mode, passive, fine, active, pred


def test_measured_curve_matches_the_prediction(measured):
    """From 2 to 150 Hz (coherence > 0.8) the measured curve lies on the predicted one or below it
    (on average by at most 0.6 dB for the loop shaping, 2.5 dB for the LQG), never above by more
    than 0.3 dB.

    Below, not centred: the simulated plant reads a boxcar average and applies the force from the
    tick it is computed, half a sample less lag than the analysis's point sample + one-sample
    delay. With the tuned loop shaping's loop gain that is worth 0.3-0.5 dB (the seed's 15 Hz
    design: 0.1-0.25 dB; a noise-free sine shows the same offset), with the tuned LQG's much
    higher in-band gain 1-2 dB: the prediction the tuners worked on is the conservative side.
    """
    mode, _, _, active, pred = measured
    f = active.freqs_hz[1:]
    sel = (f >= 2.0) & (f <= 150.0) & (active.coherence[1:] > 0.8)
    assert sel.sum() > 250
    err = 20 * np.log10(np.abs(active.T[1:][sel])) - 20 * np.log10(np.abs(pred.transmissibility[sel]))
    assert -OFFSET_DB[mode] < np.mean(err) < 0.0, np.mean(err)
    assert np.percentile(err, 97.5) < 0.3, np.percentile(err, 97.5)
    assert np.percentile(err, 2.5) > -2 * OFFSET_DB[mode], np.percentile(err, 2.5)  # offset + estimate noise


def test_measured_isolation_meets_the_issue_targets(measured):
    """Resonance >= 30 dB below passive, 30 Hz >= 3 dB better than passive, 100 Hz not worse,
    all measured (both curves from the recording, +-1 Hz averages)."""
    _, passive, active, _, _ = measured
    f0, _ = passive.peak()
    assert 8.5 < f0 < 10.0
    assert passive.db_at(f0) - active.db_at(f0) >= 30.0
    assert active.db_at(30.0, 1.0) - passive.db_at(30.0, 1.0) <= -3.0
    assert active.db_at(100.0, 1.0) - passive.db_at(100.0, 1.0) <= 0.0
    band = (active.freqs_hz >= 1.0) & (active.freqs_hz <= 150.0)
    assert np.max(20 * np.log10(np.abs(active.T[band]))) <= 0.5   # measured peak: estimate noise allowed
