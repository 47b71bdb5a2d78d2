"""Benchmark case ``rig``: ``avis diagnose`` on a 215 s single-mount rig recording (Silverbox-sized).

The recording is generated here, at the Silverbox's rate and length (10^7 / 2^14 Hz, 131072
samples): a rig with a cubic spring driven by a random-phase multisine for the first 40 s and
band-limited noise after it, 0.5 % output noise. The row is the wall time of the whole command
in a fresh interpreter (imports, reading, diagnosis, JSON), against the 10 s target.
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from avis.bench.rows import Row

RATE_HZ = 1e7 / 2**14
RIG_YAML = """format: avis-rig/1
rig: bench-rig
kind: single_mount
single_mount:
  mass_kg: 1.0
  spring_stiffness_N_per_m: 190000
  actuator_damping_Ns_per_m: 40
  input_gain_N_per_unit: 190000
  fit: [k, Da, gain]
"""


def _rig_recording(directory: Path, n: int) -> tuple[Path, Path]:
    from avis.recording import write_recording
    from avis.tools.identification import excitation as ex
    from avis.tools.identification.rig_fit import RigModel, simulate

    periodic = ex.multisine(1024, 24, RATE_HZ, (0.5, 200.0), seed=1).signal
    noise = ex.band_limited_noise(n / RATE_HZ, RATE_HZ, (0.5, 200.0), seed=2).signal
    u = 0.03 * np.concatenate([periodic, noise[periodic.size:]])[:n]
    model = RigModel(1.0, (2 * np.pi * 68.0) ** 2, 2 * 0.05 * 2 * np.pi * 68.0, (2 * np.pi * 68.0) ** 2,
                     cubic_N_per_m3=7e5)
    x = simulate(model, u, RATE_HZ, oversample=8)
    x = x + 0.005 * np.std(x) * np.random.default_rng(3).standard_normal(n)
    rec = write_recording(directory / "rig.csv", ["t", "u1", "x1"], np.column_stack([np.arange(n) / RATE_HZ, u, x]),
                          RATE_HZ, {"excitation": ["u1"], "units": {"u1": "V", "x1": "V"}})
    cfg = directory / "bench-rig-config.yaml"  # not rig.yaml: that is the recording's sidecar
    cfg.write_text(RIG_YAML, encoding="utf-8")
    return rec, cfg


def rig_rows(quick: bool) -> list[Row]:
    """Wall time of ``avis diagnose`` on a 215 s rig recording (60 s in quick mode)."""
    n = 36621 if quick else 131072
    with tempfile.TemporaryDirectory() as d:
        rec, cfg = _rig_recording(Path(d), n)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "avis", "diagnose", str(rec), "--config", str(cfg), "--json",
                               f"{d}/dg.json", "--quiet"], capture_output=True, text=True)
        wall = time.perf_counter() - t0
    note = "target < 10 s for 215 s; includes interpreter start"
    if proc.returncode != 0:
        note = f"exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ''}"
    return [Row(f"avis diagnose, rig, {n / RATE_HZ:.0f} s at {RATE_HZ:.2f} Hz", "wall time", value=wall, unit="s",
                note=note)]
