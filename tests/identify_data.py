"""Test data for the identification tests: exact sampled responses of the seed's table model.

Not a test module. The plant's continuous model (avis.plant.state_space) is discretised with a
zero-order hold (scipy.signal.cont2discrete) and driven sample by sample, with the runtime's
tick order: the sensors are read, then the forces written and held until the next tick. Each
reading is the mean of the signal over the interval that just ended (an integrating ADC, as
avis.drivers.sim does; ``sensor="point"`` samples at the instant instead), see
tools/updating.sampled_frf. Independent of avis.drivers.sim on purpose: the identification
tests check against the physics, not against another implementation of the same sampling.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.linalg
import scipy.signal

from avis.plant import TableParameters, state_space
from avis.recording import standard_columns, write_recording


def _modal_filter(Ad: np.ndarray, Bd: np.ndarray, w: np.ndarray) -> np.ndarray:
    """States x[n] of x[n+1] = Ad x[n] + Bd w[n], x[0] = 0, via the eigenbasis (fast)."""
    lam, V = np.linalg.eig(Ad)
    # A defective (Jordan) or nearly defective matrix would make the eigenbasis useless.
    assert np.linalg.cond(V) < 1e8, "modal simulation needs simple eigenvalues"
    drive = w @ np.linalg.solve(V, Bd).T  # (n, nstates), modal inputs
    xm = np.empty_like(drive, dtype=complex)
    for k in range(lam.size):
        # xm[n+1] = lam xm[n] + drive[n]  ->  xm = lfilter([0, 1], [1, -lam], drive)
        xm[:, k] = scipy.signal.lfilter([0.0, 1.0], [1.0, -lam[k]], drive[:, k])
    return np.real(xm @ V.T)


def _floor_model(freq_hz: float = 15.0, zeta: float = 0.3, lowpass_hz: float = 80.0):
    """Floor under the four springs, states [d, d', n1, n2] per spring (16 in all).

    d_i'' = -w_i^2 d_i - 2 z w_i d_i' + n2_i, with the driving noise low-passed twice
    (n1' = a1 (n - n1), n2' = a2 (n1 - n2), corners near ``lowpass_hz``) so the floor
    acceleration has no content near the Nyquist frequency (as behind a real accelerometer's
    anti-alias filter). The four springs get slightly different corners so every eigenvalue is
    simple and the modal simulation stays well conditioned. Returns A_f (16, 16), B_f (16, 4)
    and the acceleration output C_f (4, 16); d, d' and b = d'' are exactly consistent.
    """
    spread = np.array([1.0, 1.03, 1.06, 1.09])
    w = np.diag(2 * np.pi * freq_hz * spread)
    a1 = np.diag(2 * np.pi * lowpass_hz * spread)
    a2 = np.diag(2 * np.pi * 1.2 * lowpass_hz * spread)
    I, Z = np.eye(4), np.zeros((4, 4))
    A = np.block([[Z, I, Z, Z], [-w @ w, -2 * zeta * w, Z, I], [Z, Z, -a1, Z], [Z, Z, a2, -a2]])
    B = np.vstack([Z, Z, a1, Z])
    C = np.hstack([-w @ w, -2 * zeta * w, Z, I])
    return A, B, C


def simulate_table(p: TableParameters, duration_s: float = 60.0, fs: float = 2000.0, *, seed: int = 0,
                   force_rms_N: float = 1.0, inputs_active=(0, 1, 2, 3), sensor_noise_rms: float = 0.0,
                   floor_rms_m_per_s2: float = 0.0, force_band_hz: float = 200.0,
                   floor_independent: float = 0.2, sensor: str = "average") -> dict[str, np.ndarray]:
    """Random uncorrelated actuator forces (band-limited), optional floor motion and sensor noise.

    The floor is a common heave plus ``floor_independent`` times independent motion under each
    spring, each a second-order process around 15 Hz (:func:`_floor_model`), simulated together
    with the table so that d, d' and b are consistent.

    Returns a dict with t, u (n, 4), y (n, 4) collocated accelerations, b (n, 4) floor
    accelerations under the springs, x (n, 4) displacements at the actuator points, fs.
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
    noise_in = np.zeros((n, 4))
    if floor_rms_m_per_s2 > 0:
        noise_in = rng.standard_normal((n, 1)) + floor_independent * rng.standard_normal((n, 4))
    ss = state_space(p)
    Af, Bf, Cf = _floor_model()
    # Augmented system: states [x (6), floor (16)], inputs [u (4), n (4)].
    Bu, Bd, Bdd = ss.B_u, ss.B_d, ss.B_dd
    nf = Af.shape[0]
    A = np.block([[ss.A, np.hstack([Bd, Bdd, np.zeros((6, nf - 8))])], [np.zeros((nf, 6)), Af]])
    B = np.block([[Bu, np.zeros((6, 4))], [np.zeros((nf, 4)), Bf]])
    C, D = ss.output("actuator_accel")
    Cy = np.hstack([C, D[:, 4:8], D[:, 8:12], np.zeros((4, nf - 8))])
    Dy = np.hstack([D[:, :4], np.zeros((4, 4))])
    Cx, _ = ss.output("actuator_disp")
    Ad, Bdisc, _, _, _ = scipy.signal.cont2discrete((A, B, Cy, Dy), T, method="zoh")
    # Interval integrals of the state (Phi1, Gamma1): states [x, w, xi], w held, xi' = x.
    ns, nw = A.shape[0], B.shape[1]
    F = np.zeros((2 * ns + nw, 2 * ns + nw))
    F[:ns, :ns], F[:ns, ns:ns + nw], F[ns + nw:, :ns] = A, B, np.eye(ns)
    E = scipy.linalg.expm(F * T)
    Phi1, Gam1 = E[ns + nw:, :ns], E[ns + nw:, ns:ns + nw]
    Cb = np.hstack([np.zeros((4, 6)), Cf])
    # Superposition: the force and the floor parts separately, so the floor can be scaled to
    # the requested rms afterwards.
    parts = []
    for w in (np.hstack([u, np.zeros_like(noise_in)]), np.hstack([np.zeros_like(u), noise_in])):
        x = _modal_filter(Ad, Bdisc, w)
        x_prev = np.vstack([np.zeros((1, x.shape[1])), x[:-1]])
        w_prev = np.vstack([np.zeros((1, w.shape[1])), w[:-1]])
        if sensor == "point":
            # Sampled at t_n, just before w[n] acts: y[n] = C x[n] + D w[n-1].
            y_ = x @ Cy.T + w_prev @ Dy.T
            b_ = x @ Cb.T
        else:
            # Mean over [t_n-1, t_n): (C (Phi1 x[n-1] + Gamma1 w[n-1])) / T + D w[n-1].
            xi = x_prev @ Phi1.T + w_prev @ Gam1.T
            y_ = xi @ Cy.T / T + w_prev @ Dy.T
            b_ = xi @ Cb.T / T
        parts.append((y_, b_, x[:, :6] @ Cx.T))
    g = floor_rms_m_per_s2 / parts[1][1].std() if floor_rms_m_per_s2 > 0 else 0.0
    y = parts[0][0] + g * parts[1][0]
    b = g * parts[1][1]
    xa = parts[0][2] + g * parts[1][2]
    if sensor_noise_rms > 0:
        y = y + sensor_noise_rms * rng.standard_normal(y.shape)
    return {"t": np.arange(n) * T, "u": u, "y": y, "b": b, "x": xa, "fs": fs}


def write_sim_recording(path: Path, sim: dict[str, np.ndarray], prefixes=("u", "y", "b"), meta=None) -> Path:
    """Write a simulate_table result as an interchange-format recording."""
    cols = standard_columns(prefixes)
    data = np.column_stack([sim["t"]] + [sim[p] for p in prefixes])
    m = {"mode": "open_loop", "excitation": [f"u{i}" for i in range(1, 5)], "payload": "test"}
    m.update(meta or {})
    return write_recording(path, cols, data, sim["fs"], m)
