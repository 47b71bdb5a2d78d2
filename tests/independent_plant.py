"""A table recording generator written from the seed paper alone, sharing no code with avis.

The diagnosis must hold on recordings that its own simulator did not make (the simulator and the
fitted model share the catalogue of physics, so agreement between them proves less). This one
builds the plate from the point positions (eqs. 5-14 and the momentum balances 15-19, not the
printed matrices 21-26), integrates it with scipy on a time grid eight times finer than the
loop's, holds each force over its loop period, and acquires the readings the way a DAQ does.

Floor: rigid, three degrees of freedom, band-limited random acceleration. Optional: a payload
resonance (a second mass at the centroid on its own spring). Acquisition: an analog Butterworth
anti-aliasing filter, a delay in eighths of a sample, a point or integrating ADC, white sensor
noise, and the forces and readings in volts with or without the calibration in the sidecar.
Excitation: band-limited random force per actuator at rising levels, or one random-phase
multisine per actuator on the same lines (which cannot identify a 4 x 4 FRF).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.signal as sig
import yaml

L1, L2, A = 0.348, 0.300, 0.055
#: Spring and actuator points as (eta, xi): z = z_c + eta phi_x + xi phi_y (eqs. 5-12).
SPR = np.array([(-L2 / 2, L1 / 2), (-L2 / 2, -L1 / 2), (L2 / 2, -L1 / 2), (L2 / 2, L1 / 2)])  # (eta, xi)
ACT = np.array([(-L2 / 2, L1 / 2 - A), (-L2 / 2, A - L1 / 2), (L2 / 2, A - L1 / 2), (L2 / 2, L1 / 2 - A)])


def rows(P):
    """z_i = z_c + eta_i phi_x + xi_i phi_y at the points P (eqs. 5-12)."""
    return np.column_stack([np.ones(4), P[:, 0], P[:, 1]])


def build(m=19.274, Jxx=0.313, Jyy=0.228, k=6958.0, ka=8902.0, Da=20.0, res=None):
    """Continuous state space: inputs u1..u4 and the floor's (z, phi_x, phi_y) acceleration, outputs y1..y4, b1..b4."""
    Ts, Ta = rows(SPR), rows(ACT)
    M = np.diag([m, Jxx, Jyy])
    K = k * Ts.T @ Ts + ka * Ta.T @ Ta
    D = Da * Ta.T @ Ta
    Kd = k * Ts.T @ Ts + ka * Ta.T @ Ta  # generalized force per floor generalized displacement
    Dd = Da * Ta.T @ Ta
    Fu = Ta.T
    n = 3
    # second-order form with extra dofs
    Mx, Kx, Dx = M.copy(), K.copy(), D.copy()
    Fux, Kdx, Ddx = Fu.copy(), Kd.copy(), Dd.copy()
    out_rows = Ta  # accel at actuator points from plate dofs
    if res is not None:  # payload mass m2 at centroid on spring k2, damper c2 (heave only)
        f, zeta, m2 = res
        k2 = m2 * (2 * np.pi * f) ** 2
        c2 = 2 * zeta * np.sqrt(k2 * m2)
        e = np.array([1.0, 0, 0])
        Mx = np.block([[Mx, np.zeros((n, 1))], [np.zeros((1, n)), np.array([[m2]])]])
        Kx = np.block([[Kx + k2 * np.outer(e, e), -k2 * e[:, None]], [-k2 * e[None, :], np.array([[k2]])]])
        Dx = np.block([[Dx + c2 * np.outer(e, e), -c2 * e[:, None]], [-c2 * e[None, :], np.array([[c2]])]])
        Fux = np.vstack([Fux, np.zeros((1, 4))])
        Kdx = np.vstack([Kdx, np.zeros((1, 3))])
        Ddx = np.vstack([Ddx, np.zeros((1, 3))])
        out_rows = np.column_stack([out_rows, np.zeros(4)])
        n += 1
    N = Mx.shape[0]
    Mi = np.linalg.inv(Mx)
    # states: q (N), q' (N), floor g (3), floor g' (3); inputs: u (4), floor accel (3)
    Ac = np.zeros((2 * N + 6, 2 * N + 6))
    Ac[:N, N:2 * N] = np.eye(N)
    Ac[N:2 * N, :N] = -Mi @ Kx
    Ac[N:2 * N, N:2 * N] = -Mi @ Dx
    Ac[N:2 * N, 2 * N:2 * N + 3] = Mi @ Kdx
    Ac[N:2 * N, 2 * N + 3:] = Mi @ Ddx
    Ac[2 * N:2 * N + 3, 2 * N + 3:] = np.eye(3)
    Bc = np.zeros((2 * N + 6, 7))
    Bc[N:2 * N, :4] = Mi @ Fux
    Bc[2 * N + 3:, 4:] = np.eye(3)
    # outputs: plate accel at actuator points (4), floor accel at spring points (4)
    Cc = np.zeros((8, 2 * N + 6))
    Cc[:4] = out_rows @ Ac[N:2 * N]
    Dc = np.zeros((8, 7))
    Dc[:4] = out_rows @ Bc[N:2 * N]
    Dc[4:, 4:] = Ts
    return Ac, Bc, Cc, Dc


def generate(out: Path, *, seed=1, fs=2000.0, T=60.0, over=8, levels=(0.5, 1.0, 2.0), band=(1.0, 400.0),
             floor_rms=5 * 2e-3, noise=20 * 1e-4, delay_fine=0, adc="integrating", aa=None, volts=None,
             truth=None, res=None, multisine=False, skew_fine=(0, 0, 0, 0)):
    """Write ``out`` (CSV) and its sidecar; see the module docstring for the options."""
    rng = np.random.default_rng(seed)
    n = int(T * fs)
    ff = fs * over
    Ac, Bc, Cc, Dc = build(**(truth or {}), res=res)
    Ad, Bd, Cd, Dd, _ = sig.cont2discrete((Ac, Bc, Cc, Dc), 1 / ff, method="zoh")
    # force: band-limited random per actuator at rising levels (or a random-phase multisine)
    nl = len(levels)
    seg = n // nl
    if multisine:
        # Random-phase multisines of period P on the same lines for every actuator: one
        # realisation for the whole record ("fixed"), or a new one every period ("random").
        P = int(fs)  # 1 s period
        k = np.arange(1, P // 2)
        sel = (k * fs / P >= band[0]) & (k * fs / P <= band[1])
        u = np.zeros((n, 4))
        n_per = -(-n // P)
        for j in range(4):
            for m in range(n_per):
                if m == 0 or multisine == "random":
                    X = np.zeros(P // 2 + 1, complex)
                    X[k[sel]] = np.exp(1j * rng.uniform(0, 2 * np.pi, sel.sum()))
                    x = np.fft.irfft(X, P)
                    x /= x.std()
                part = u[m * P:(m + 1) * P, j]
                part[:] = x[:part.size]
    else:
        sos = sig.butter(4, [band[0], min(band[1], 0.45 * fs)], "bandpass", fs=fs, output="sos")
        u = sig.sosfilt(sos, rng.standard_normal((n + 4000, 4)), axis=0)[4000:]
        u /= u.std(axis=0)
    for i, lv in enumerate(levels):
        u[i * seg:(i + 1) * seg if i < nl - 1 else n] *= lv
    # floor: rigid 3-dof band-limited acceleration at the fine rate
    sosf = sig.butter(2, [2.0, 150.0], "bandpass", fs=ff, output="sos")
    fl = sig.sosfilt(sosf, rng.standard_normal((n * over + 20000, 3)), axis=0)[20000:]
    fl *= floor_rms / fl[:, 0].std()
    fl[:, 1:] /= 0.3  # tilts [rad/s^2] comparable at the corners
    U = np.repeat(u, over, axis=0)
    inp = np.column_stack([U, fl])
    # The state recursion in modal form, one first-order lfilter per mode (dlsim loops in Python).
    w, V = np.linalg.eig(Ad)
    Vi = np.linalg.inv(V)
    Bm = Vi @ Bd
    Cm = Cd @ V
    xm = np.empty((inp.shape[0], Ad.shape[0]), complex)
    drive = inp @ Bm.T
    for i in range(Ad.shape[0]):
        xm[:, i] = sig.lfilter([0, 1.0], [1.0, -w[i]], drive[:, i])  # x[k+1] = w x[k] + b u[k]
    xo = (xm @ Cm.T).real
    yf = xo + inp @ Dd.T                      # right limits (the force of this fine step acting)
    prev = np.vstack([inp[:1], inp[:-1]])
    yl = xo + prev @ Dd.T                     # left limits (what a reading at a tick instant sees)
    acc_r, acc_l = yf[:, :4], yl[:, :4]
    if aa is not None:
        fc, order = aa
        z, p, kk = sig.butter(order, 2 * np.pi * fc, analog=True, output="zpk")
        sos_aa = sig.zpk2sos(*sig.bilinear_zpk(z, p, kk, ff))
        acc_r = acc_l = sig.sosfilt(sos_aa, acc_r, axis=0)  # the filter smooths the jump away
    if delay_fine:
        acc_r = np.vstack([np.zeros((delay_fine, 4)), acc_r[:-delay_fine]])
        acc_l = np.vstack([np.zeros((delay_fine, 4)), acc_l[:-delay_fine]])
    for i, d in enumerate(skew_fine):  # a multiplexed converter reads the channels one after another
        if d:
            acc_r[:, i] = np.concatenate([np.zeros(d), acc_r[:-d, i]])
            acc_l[:, i] = np.concatenate([np.zeros(d), acc_l[:-d, i]])
    # row k read at t_k = k/fs; point = left limit at t_k; integrating = trapezoid mean over [t_{k-1}, t_k],
    # one trapezoid per fine step from its right limit at the start to its left limit at the end: a delayed
    # or skewed channel's force jump falls inside the interval, and a trapezoid of left limits there would
    # read the feedthrough half a fine step late.
    if adc == "point":
        y = acc_l[::over][:n]
    else:
        j0 = np.arange(n - 1) * over
        tot = np.zeros((n - 1, 4))
        for m in range(over):
            tot += 0.5 * (acc_r[j0 + m] + acc_l[j0 + m + 1])
        y = np.vstack([np.zeros((1, 4)), tot / over])
    y = y + noise * rng.standard_normal(y.shape)
    b = yf[::over, 4:][:n] + 1e-5 * rng.standard_normal((n, 4))
    t = np.arange(n) / fs
    cols = ["t", "u1", "u2", "u3", "u4", "y1", "y2", "y3", "y4", "b1", "b2", "b3", "b4"]
    uu = u.copy()
    meta = {"format": "avis-recording/1", "sample_rate_hz": fs, "mode": "open_loop", "controller": None,
            "excitation": ["u1", "u2", "u3", "u4"], "payload": "default", "notes": "independent generator"}
    if volts is not None:  # u in amplifier volts (12.5 N/V), y in sensor volts (0.1 V per m/s^2)
        uu = u / 12.5
        y = y * 0.1
        meta["units"] = {**{f"u{i}": "V" for i in range(1, 5)}, **{f"y{i}": "V" for i in range(1, 5)}}
        if volts == "calibrated":
            meta["calibration"] = {**{f"u{i}": 12.5 for i in range(1, 5)}, **{f"y{i}": 10.0 for i in range(1, 5)}}
    data = np.column_stack([t, uu, y, b])
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(out, data, delimiter=",", header=",".join(cols), comments="", fmt="%.9g")
    out.with_suffix(".yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return out
