"""``avis commission`` as a user runs it: the command line against the real daemon subprocess,
through the simulated plant driver and through the CAN and serial emulators (the hardware
path: frames, CRCs, the link), on a table whose truth is the seed's pre-update values.

Slow: each run is about 100 s of loop time (64 s of excitation, 32 s of active measurement)
plus the design; through CAN and serial at 2 kHz on the 2-core VM the loop overruns (the
emulated plant steps once per tick, so the data stay exact) and a run takes 5-10 minutes.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from avis.recording import read_recording

from test_can_hil import Hil
from test_commission import TRUTH, table_config

pytestmark = [pytest.mark.hil, pytest.mark.slow]


@pytest.mark.parametrize("bus", ["sim", "can", "serial"])
def test_commission_command_through_the_driver(tmp_path, bus):
    cfg = table_config(tmp_path)
    # The timing watchdog at its most lenient, as in the other HIL tests (test_can_hil's
    # hil_payload): the daemon and the emulator in lockstep on a loaded 2-core VM skip most
    # slots (73 % in one run), which the lockstep makes harmless to the data; this test is
    # about the commissioning through the link, not about the machine's timing.
    cfg.write_text(cfg.read_text() + "\nsupervisor:\n  timing_fault_fraction: 0.9\n")
    # Three samples during the excitation come later than the read timeout (a stalled node or
    # link, order kept): each costs its tick (untrusted, so the estimator drops its period), and
    # none may pair a later reading with an earlier force (the serial path's refused fits before
    # the drivers dropped late samples). The emulators count samples, so the faults are
    # deterministic; the excitation (4 blocks of 4 periods of 8000 samples, period 0 transient)
    # starts at sample S, 2000-6200 in the runs seen. With S < 12000 these land in period 0 or 1
    # of blocks 0, 2 and 3, each of which keeps two consecutive clean steady periods (2 and 3).
    faults = () if bus == "sim" else ("late:12000", "late:76000", "late:108000")
    hil = Hil(tmp_path / bus, bus, config=cfg, faults=faults)
    work = tmp_path / "work"
    try:
        proc = subprocess.run([sys.executable, "-m", "avis", "commission", "--socket", str(hil.sock), "--work",
                               str(work), "--measure", "30", "--quiet"], capture_output=True, text=True, timeout=1500)
        st = hil.status()
    finally:
        hil.close()
    assert proc.returncode == 0, proc.stdout + proc.stderr + hil.logs()
    state = json.loads((work / "state.json").read_text())
    for name, true in TRUTH.items():
        p = state["identify"]["parameters"][name]
        assert abs(p["updated"] - true) < 0.01 * true, (bus, name, p)
        assert abs(p["updated"] - true) < 3.0 * p["std"], (bus, name, p)
    assert state["design"]["passed"]
    assert abs(state["verify"]["comparison"]["peak_difference_db"]) <= 1.0, state["verify"]
    assert st["mode"] == "loop_shaping" and st["fault"] is None
    assert "PASSED" in (work / "report" / "index.html").read_text()
    if faults:  # injected, inside the excitation, each one tick without a reading of its own
        assert [e["sample"] for e in hil.injected() if e["kind"] == "late"] == [12000, 76000, 108000]
        seq = np.concatenate([read_recording(f).column("seq") for f in state["excite"]["files"]])
        assert np.count_nonzero(seq < 0) == len(faults), np.flatnonzero(seq < 0)
    print(f"{bus}: " + proc.stdout.strip().replace("\n", " | "))
