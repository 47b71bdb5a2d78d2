"""``avis demo`` end to end (the README's first command), as a user runs it (30 s; real-time
scheduling when permitted, which on a loaded 2-core machine is what keeps the 2 kHz loop from
skipping slots): slow."""
from __future__ import annotations

import re
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.hil, pytest.mark.slow]


def test_demo_runs_swaps_and_reports_isolation(tmp_path):
    out = subprocess.run([sys.executable, "-m", "avis", "demo", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    m = re.search(r"->\s+([-\d.]+) dB better isolation", out.stdout)
    assert m and float(m.group(1)) >= 15.0, out.stdout
    assert "payload swap: default -> heavy_instrument" in out.stdout
    assert "faults: none" in out.stdout
    png = tmp_path / "demo_transmissibility.png"
    assert png.stat().st_size > 20_000
