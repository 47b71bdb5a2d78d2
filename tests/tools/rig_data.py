"""Simulated single-mount rig recordings for the rig tests.

:func:`simulate_rig_ivp` integrates the rig's equation

    m x'' + D x' + K x + k3 x^3 + Fc tanh(x' / v_s) = g u(t)

with ``scipy.integrate.solve_ivp`` (LSODA, tight tolerances) on the input interpolated
band-limited to 16 x the rate, independently of the tool's simulator; it is slow (tens of
microseconds per step in Python), so the tests use it to check the tool's simulator on a short
record (tests/tools/identification/test_rig_fit.py) and generate their longer recordings with
that checked simulator at 16 x oversampling (:func:`simulate_rig`). The fit under test works
in the frequency domain and never calls the simulator, so this is not circular. Output noise is
white Gaussian with a fixed seed.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.integrate
import scipy.signal

from avis.recording import write_recording

FS = 250.0
MASS, K, D, GAIN = 1.0, (2 * np.pi * 12.0) ** 2, 2 * 0.04 * (2 * np.pi * 12.0), (2 * np.pi * 12.0) ** 2


def simulate_rig(u: np.ndarray, fs: float = FS, *, k3: float = 0.0, fc: float = 0.0, m: float = MASS, k: float = K,
                 d: float = D, g: float = GAIN, v_s: float = 1e-3) -> np.ndarray:
    """Displacement of the rig at the samples of ``u``, from rest (the checked simulator, 16 x)."""
    from avis.tools.identification.rig_fit import RigModel, simulate

    model = RigModel(m, k, d, g, cubic_N_per_m3=k3, coulomb_N=fc, friction_velocity_m_per_s=v_s)
    return simulate(model, u, fs, oversample=16)


def simulate_rig_ivp(u: np.ndarray, fs: float = FS, *, k3: float = 0.0, fc: float = 0.0, m: float = MASS,
                     k: float = K, d: float = D, g: float = GAIN, v_s: float = 1e-3) -> np.ndarray:
    """Displacement of the rig at the samples of ``u``, from rest, by solve_ivp (slow; short records)."""
    R = 16
    uu = scipy.signal.resample_poly(np.asarray(u, float), R, 1)
    tt = np.arange(uu.size) / (fs * R)

    def rhs(t: float, z: np.ndarray) -> list[float]:
        x, v = z
        force = g * np.interp(t, tt, uu) - d * v - k * x - k3 * x**3 - fc * np.tanh(v / v_s)
        return [v, force / m]

    t_eval = np.arange(u.size) / fs
    sol = scipy.integrate.solve_ivp(rhs, (0.0, t_eval[-1]), [0.0, 0.0], t_eval=t_eval, method="LSODA",
                                    rtol=1e-9, atol=1e-12)
    assert sol.success, sol.message
    return sol.y[0]


def write_rig_recording(path: Path, u: np.ndarray, x: np.ndarray, fs: float = FS, *, noise: float = 0.0,
                        seed: int = 0, output: str = "x1") -> Path:
    """Write u1 and the (noisy) output as an interchange recording."""
    rng = np.random.default_rng(seed)
    y = x + noise * rng.standard_normal(x.size)
    data = np.column_stack([np.arange(u.size) / fs, u, y])
    return write_recording(path, ["t", "u1", output], data, fs, {"excitation": ["u1"], "units": {"u1": "V", output: "V"}})


RIG_YAML = """format: avis-rig/1
rig: test-rig
kind: single_mount
single_mount:
  mass_kg: 1.0
  spring_stiffness_N_per_m: {k}
  actuator_damping_Ns_per_m: {d}
  input_gain_N_per_unit: {g}
  input: force
  output: disp
  fit: [k, Da, gain]
"""


def write_rig_file(path: Path, k: float = 1.1 * K, d: float = 1.3 * D, g: float = 0.9 * GAIN) -> Path:
    """A rig file whose nominal values are off by 10-30 % (the data must update them)."""
    path.write_text(RIG_YAML.format(k=k, d=d, g=g), encoding="utf-8")
    return path
