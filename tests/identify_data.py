"""Test data for the identification tests: exact sampled responses of the seed's table model.

Not a test module. The plant's continuous model (avis.plant.state_space) is discretised with a
zero-order hold (scipy.signal.cont2discrete) and driven sample by sample, with the runtime's
tick order: the sensors are read, then the forces written and held until the next tick, so the
acceleration feedthrough of a force appears one sample later (tools/updating.table_frf).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.signal

from avis.plant import TableParameters, state_space
from avis.tools.recording import standard_columns, write_recording


def _modal_filter(Ad: np.ndarray, Bd: np.ndarray, w: np.ndarray) -> np.ndarray:
    """States x[n] of x[n+1] = Ad x[n] + Bd w[n], x[0] = 0, via the eigenbasis (fast)."""
    lam, V = np.linalg.eig(Ad)
    drive = w @ np.linalg.solve(V, Bd).T  # (n, nstates), modal inputs
    xm = np.empty_like(drive, dtype=complex)
    for k in range(lam.size):
        # xm[n+1] = lam xm[n] + drive[n]  ->  xm = lfilter([0, 1], [1, -lam], drive)
        xm[:, k] = scipy.signal.lfilter([0.0, 1.0], [1.0, -lam[k]], drive[:, k])
    return np.real(xm @ V.T)


def simulate_table(p: TableParameters, duration_s: float = 60.0, fs: float = 2000.0, *, seed: int = 0,
                   force_rms_N: float = 1.0, inputs_active=(0, 1, 2, 3), sensor_noise_rms: float = 0.0,
                   floor_rms_m_per_s2: float = 0.0, force_band_hz: float = 200.0) -> dict[str, np.ndarray]:
    """Random uncorrelated actuator forces (band-limited), optional floor motion and sensor noise.

    Returns a dict with t, u (n, 4), y (n, 4) collocated accelerations, b (n, 4) floor
    accelerations under the springs, x (n, 4) displacements at the actuator points.
    """
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * fs))
    T = 1.0 / fs
    sos = scipy.signal.butter(4, force_band_hz, fs=fs, output="sos")
    u = np.zeros((n, 4))
    for j in inputs_active:
        u[:, j] = scipy.signal.sosfilt(sos, rng.standard_normal(n))
    if inputs_active:
        u[:, list(inputs_active)] *= force_rms_N / u[:, list(inputs_active)].std(axis=0)
    # Floor: one common heave plus small independent parts, band 1-50 Hz, as acceleration;
    # d and d' by integrating (the plant wants displacement and velocity under the springs).
    b = np.zeros((n, 4))
    d = np.zeros((n, 4))
    dd = np.zeros((n, 4))
    if floor_rms_m_per_s2 > 0:
        fsos = scipy.signal.butter(2, [1.0, 50.0], btype="band", fs=fs, output="sos")
        common = scipy.signal.sosfilt(fsos, rng.standard_normal(n))
        for i in range(4):
            b[:, i] = common + 0.2 * scipy.signal.sosfilt(fsos, rng.standard_normal(n))
        b *= floor_rms_m_per_s2 / b.std()
        # Trapezoidal integration with a weak high-pass keeps the displacement bounded.
        hp = scipy.signal.butter(1, 0.3, btype="high", fs=fs, output="sos")
        dd = scipy.signal.sosfilt(hp, np.cumsum(b, axis=0) * T, axis=0)
        d = scipy.signal.sosfilt(hp, np.cumsum(dd, axis=0) * T, axis=0)
    ss = state_space(p)
    w = np.hstack([u, d, dd])
    C, D = ss.output("actuator_accel")
    Cx, _ = ss.output("actuator_disp")
    Ad, Bd, _, _, _ = scipy.signal.cont2discrete((ss.A, ss.B, C, D), T, method="zoh")
    x = _modal_filter(Ad, Bd, w)
    # Read-then-write tick: y[n] = C x[n] + D w[n-1] (the held input that produced x[n]).
    w_prev = np.vstack([np.zeros((1, w.shape[1])), w[:-1]])
    y = x @ C.T + w_prev @ D.T
    if sensor_noise_rms > 0:
        y = y + sensor_noise_rms * rng.standard_normal(y.shape)
    return {"t": np.arange(n) * T, "u": u, "y": y, "b": b, "x": x @ Cx.T, "fs": fs}


def write_sim_recording(path: Path, sim: dict[str, np.ndarray], prefixes=("u", "y", "b"), meta=None) -> Path:
    """Write a simulate_table result as an interchange-format recording."""
    cols = standard_columns(prefixes)
    data = np.column_stack([sim["t"]] + [sim[p] for p in prefixes])
    m = {"mode": "open_loop", "excitation": [f"u{i}" for i in range(1, 5)], "payload": "test"}
    m.update(meta or {})
    return write_recording(path, cols, data, sim["fs"], m)
