"""Stage recordings generated in closed loop for the stage tests (tools/identification/stage_fit.py).

A guided mass (m = 2 kg, viscous D = 8 N s/m, g = 10 N per unit of the controller output) in a
PD position loop at 1 kHz (kp = 7000 /m, kd = 50 s/m: about 30 Hz bandwidth), its position read
by an encoder of 0.1 um resolution, a white force noise of 0.3 N rms on the motor force, and a
band-limited random position reference (0.05-2 Hz, 5 mm rms). The loop is integrated by the
tool's :func:`simulate_loop` at 20 midpoint steps per sample (the fit under test never calls it
with the true model, and its instruments run at 4 steps). The rig file's nominal values are
20-25 % off, so the data must update them.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from avis.recording import write_recording

FS = 1000.0
MASS, DAMPING, GAIN = 2.0, 8.0, 10.0
KP, KD = 7000.0, 50.0
QUANTUM, FORCE_NOISE, V_S = 1e-7, 0.3, 2e-3

STAGE_YAML = """format: avis-rig/1
rig: test-stage
kind: stage
stage:
  mass_kg: {m}
  damping_Ns_per_m: {d}
  input_gain_N_per_unit: {g}
  fit: [m, D]
  controller:
    kp_unit_per_m: {kp}
    kd_unit_s_per_m: {kd}
"""


def write_stage_file(path: Path, m: float = 1.25 * MASS, d: float = 1.25 * DAMPING, g: float = GAIN) -> Path:
    """A stage file whose nominal mass and damping are 25 % off."""
    path.write_text(STAGE_YAML.format(m=m, d=d, g=g, kp=KP, kd=KD), encoding="utf-8")
    return path


def reference(seconds: float, seed: int = 1) -> np.ndarray:
    from avis.tools.identification import excitation as ex

    r = ex.band_limited_noise(seconds, FS, (0.05, 2.0), seed=seed).signal
    return 0.005 * r / np.std(r)


def write_stage_recording(path: Path, seconds: float = 30.0, seed: int = 1, *, with_reference: bool = True,
                          **effects) -> Path:
    """A closed-loop stage recording: r1 (reference), u1 (controller output), x1 (encoder) [m]."""
    from avis.tools.identification.stage_fit import Loop, StageModel, simulate_loop

    r = reference(seconds, seed)
    noise = FORCE_NOISE * np.random.default_rng(seed + 100).standard_normal(r.size)
    true = StageModel(MASS, DAMPING, GAIN, friction_velocity_m_per_s=V_S, **effects)
    run = simulate_loop(true, Loop(KP, KD), r, FS, substeps=20, force_noise=noise, quantum_m=QUANTUM)
    cols, data = ["t", "u1", "x1"], [np.arange(r.size) / FS, run.u, run.x_read]
    if with_reference:
        cols.append("r1")
        data.append(r)
    return write_recording(path, cols, np.column_stack(data), FS,
                           {"excitation": ["r1"], "units": {"u1": "V", "x1": "m", "r1": "m"}})


def point_to_point(seconds: float, fs: float, seed: int, stroke_m: float = 0.01) -> np.ndarray:
    """A reference of point-to-point moves (cycloidal profiles of 0.2-0.6 s to random targets within
    +- stroke) with dwells of 0.05-0.3 s between them: how stages are usually moved."""
    rng = np.random.default_rng(seed)
    n = int(seconds * fs)
    r = np.zeros(n)
    i, pos = 0, 0.0
    while i < n:
        target, T, dwell = rng.uniform(-stroke_m, stroke_m), rng.uniform(0.2, 0.6), rng.uniform(0.05, 0.3)
        s = np.arange(int(T * fs)) / int(T * fs)
        seg = np.concatenate([pos + (target - pos) * (s - np.sin(2 * np.pi * s) / (2 * np.pi)),
                              np.full(int(dwell * fs), target)])
        r[i:i + seg.size] = seg[: n - i]
        i, pos = i + seg.size, target
    return r
