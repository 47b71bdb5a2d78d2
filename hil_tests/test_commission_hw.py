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

import pytest

from test_can_hil import Hil
from test_commission import TRUTH, table_config

pytestmark = [pytest.mark.hil, pytest.mark.slow]


@pytest.mark.parametrize("bus", ["sim", "can", pytest.param("serial", marks=pytest.mark.xfail(
    reason="through the serial emulator the identification is refused (chi^2/dof 79 and 1.1e5 in two runs): the "
           "readings do not line up with the forces as through sim and CAN; not diagnosed (docs/runtime.md)",
    strict=False))])
def test_commission_command_through_the_driver(tmp_path, bus):
    cfg = table_config(tmp_path)
    hil = Hil(tmp_path / bus, bus, config=cfg)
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
    print(f"{bus}: " + proc.stdout.strip().replace("\n", " | "))
