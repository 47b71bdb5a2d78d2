"""FRFs from periodic excitation in Hadamard-signed blocks (the runtime's multisine and sweep).

The runtime plays one period s_j(t) per actuator j, multiplied in block r by the sign h_rj of
a 4 x 4 Hadamard matrix, for ``periods_per_block`` whole periods; the first period after each
block switch is transient and left out (avis.runtime.excitation, the plan in the sidecar). At
every excited line f the steady periods of block r are averaged synchronously,

    U_r(f) = mean_m DFT(u over period m of block r),   Y_r(f) likewise,

and with U = [U_1 .. U_4] (inputs x blocks), Y = [Y_1 .. Y_4] (outputs x blocks),

    H(f) = Y U^-1.

U = diag(S) H^T up to noise, so its condition number is that of the Hadamard matrix (1). The
inputs are the recorded forces, not the nominal signals, so whatever the amplifier limiter or a
running controller added is accounted for: in closed loop both U and Y are the parts locked to
the injected excitation (the joint input-output method; non-periodic noise averages out of
both, Pintelon & Schoukens 2012, ch. 2 and 8).

Noise (output-error form, errors-in-variables to first order): on the DFT of each block's whole
steady run of M periods the excitation occupies every M-th bin, and the bins between carry
only noise, leakage included; d = Y - H U there gives the noise variance sigma^2_i of the run's
mean at each line (the non-excited-bins estimate, Pintelon & Schoukens ch. 2), and the row of
H has covariance Uinv^H diag(sigma^2_i / n_runs) Uinv, whose diagonal is H_std^2.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from avis.tools.identification.frf import FrfEstimate

#: A line counts as excited when every driven channel has this fraction of its largest line.
LINE_FRACTION = 1e-6


def _period_spectra(x: np.ndarray, starts: Sequence[int], P: int, bins: np.ndarray) -> np.ndarray:
    """DFT at ``bins`` of each period x[s:s+P], shape (n_periods, n_bins, n_channels)."""
    return np.stack([np.fft.rfft(x[s:s + P], axis=0)[bins] for s in starts])


def _whole(plan: Mapping[str, Any], key: str, lo: int, default: int | None = None) -> int:
    v = plan.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v) or int(v) < lo:
        raise ValueError(f"the excitation plan's {key!r} must be a whole number >= {lo}, got {v!r}")
    return int(v)


def _parse_plan(plan: Mapping[str, Any]) -> tuple[int, int, int, np.ndarray, list]:
    """period_samples, periods_per_block, transient_periods, block_signs (4 x 4 of +-1), channels."""
    if not isinstance(plan, Mapping):
        raise ValueError(f"the excitation plan must be a mapping, got {type(plan).__name__}")
    P = _whole(plan, "period_samples", 8)
    ppb = _whole(plan, "periods_per_block", 1)
    tr = _whole(plan, "transient_periods", 0, 1)
    try:
        signs = np.asarray(plan.get("block_signs"), float)
    except (TypeError, ValueError):
        signs = np.zeros(0)
    if signs.shape != (4, 4) or not np.all(np.abs(signs) == 1):
        raise ValueError(f"the excitation plan's 'block_signs' must be a 4 x 4 matrix of +-1, got "
                         f"{plan.get('block_signs')!r}")
    ch = plan.get("channels")
    if not isinstance(ch, list) or not all(isinstance(c, int) and not isinstance(c, bool) for c in ch):
        raise ValueError(f"the excitation plan's 'channels' must be a list of actuator numbers, got {ch!r}")
    return P, ppb, tr, signs, sorted(ch)


def block_frf(u: np.ndarray, y: np.ndarray, e: np.ndarray, plan: Mapping[str, Any], sample_rate_hz: float,
              start_row: int = 0, input_names: Sequence[str] = ("u1", "u2", "u3", "u4"),
              output_names: Sequence[str] = ("y1", "y2", "y3", "y4"), bad: np.ndarray | None = None) -> FrfEstimate:
    """The 4 x 4 FRF from a recording of Hadamard-block periodic excitation.

    Parameters
    ----------
    u, y, e : ndarray, shape (n, 4)
        Recorded forces [N], accelerations [m/s^2] and injected excitation [N].
    plan : mapping
        The sidecar's ``excitation_plan`` (period_samples, periods_per_block,
        transient_periods, block_signs, channels).
    sample_rate_hz : float
    start_row : int
        Row of the excitation's first sample.
    bad : ndarray of bool, shape (n,), optional
        Rows that cannot be trusted (a frame lost, stale or garbled: the recording's ``seq`` did
        not advance by one, or a fault); periods holding one are left out.

    Raises
    ------
    ValueError
        When the recording does not hold one complete block per sign row, the plan does not
        drive all four actuators, or the recorded e does not match the plan's block signs.
    """
    P, ppb, tr, signs, channels = _parse_plan(plan)
    if channels != [1, 2, 3, 4]:
        raise ValueError(f"the excitation drove actuators {channels}; the 4 x 4 FRF needs all four")
    if ppb - tr < 2:
        raise ValueError(f"{ppb} periods per block with {tr} transient leave fewer than two steady periods")
    n = u.shape[0]
    block_n = ppb * P
    n_blocks = (n - start_row) // block_n
    if n_blocks < signs.shape[0]:
        raise ValueError(f"the recording holds {max(n_blocks, 0)} complete excitation blocks of "
                         f"{block_n / sample_rate_hz:g} s from row {start_row + 2}; the 4 x 4 FRF needs "
                         f"{signs.shape[0]} (one per Hadamard sign pattern): record the whole excitation")
    Ms = ppb - tr  # steady periods per block
    bad_rows = np.zeros(n, bool) if bad is None else np.asarray(bad, bool)
    # Each block's steady periods, split where a period holds a bad row (a lost, stale or
    # garbled frame): the contiguous good pieces of >= 2 periods are used, the rest left out.
    runs: dict[int, list[tuple[int, int]]] = {r: [] for r in range(signs.shape[0])}  # (first row, periods)
    dropped = 0
    for k in range(n_blocks):
        s0 = start_row + k * block_n + tr * P
        good = [not bad_rows[s0 + m * P:s0 + (m + 1) * P].any() for m in range(Ms)]
        m = 0
        while m < Ms:
            if not good[m]:
                dropped += 1
                m += 1
                continue
            m1 = m
            while m1 < Ms and good[m1]:
                m1 += 1
            if m1 - m >= 2:
                runs[k % signs.shape[0]].append((s0 + m * P, m1 - m))
            else:
                dropped += m1 - m
            m = m1
    empty = [r + 1 for r in runs if not runs[r]]
    if empty:
        raise ValueError(f"block(s) {empty} keep fewer than two consecutive clean steady periods: the recording has "
                         f"lost, stale or garbled frames there (seq column) or the blocks are incomplete; rerun the "
                         f"excitation")
    first = runs[0][0][0]
    E0 = np.abs(np.fft.rfft(e[first:first + P], axis=0))
    peak = E0.max(axis=0)
    if np.any(peak <= 0):
        raise ValueError("the recorded excitation e1..e4 is zero on some actuator during the plan")
    bins = np.flatnonzero(np.all(E0 > LINE_FRACTION * peak[None, :], axis=1) & (np.arange(E0.shape[0]) > 0))
    if bins.size < 3:
        raise ValueError(f"only {bins.size} excited lines found in the recorded excitation")
    freqs = bins * sample_rate_hz / P
    Ue0 = np.fft.rfft(e[first:first + P], axis=0)[bins]
    # On the DFT of a steady run of M periods the excitation sits on every M-th bin; the bins
    # between hold only noise, with the same leakage as the excited ones. (The spread of
    # single-period DFTs would overstate the noise of their mean: the leakage at a period's end
    # cancels against the next period's start.) Noise of the run's mean: neighbours / M^2.
    U_bar, Y_bar, pieces = [], [], []
    n_noise = 0
    for r in range(signs.shape[0]):
        Ue = np.fft.rfft(e[runs[r][0][0]:runs[r][0][0] + P], axis=0)[bins]
        # The recorded e must carry the plan's sign pattern in this block (a misaligned plan
        # would silently mix blocks).
        ratio = np.real(np.sum(Ue * Ue0.conj(), axis=0) / np.sum(np.abs(Ue0) ** 2, axis=0))
        if not np.allclose(ratio, signs[r] * signs[0], atol=0.05):
            raise ValueError(f"the recorded e1..e4 in block {r + 1} has signs {np.round(ratio, 2).tolist()}, the plan "
                             f"says {(signs[r] * signs[0]).tolist()}: the plan does not match the data")
        total = sum(M for _, M in runs[r])
        Ub: Any = 0.0
        Yb: Any = 0.0
        piece = []
        for s0, M in runs[r]:
            UL, YL = np.fft.rfft(u[s0:s0 + M * P], axis=0), np.fft.rfft(y[s0:s0 + M * P], axis=0)
            offs = np.concatenate([np.arange(-M + 1, 0), np.arange(1, M)])
            near = np.clip(M * bins[:, None] + offs[None, :], 1, UL.shape[0] - 1)
            w = M / total  # the block's mean weights each run by its periods
            Ub = Ub + w * UL[M * bins] / M
            Yb = Yb + w * YL[M * bins] / M
            piece.append((w, UL[near] / M, YL[near] / M))
            n_noise += offs.size
        U_bar.append(Ub)
        Y_bar.append(Yb)
        pieces.append(piece)
    Umat = np.stack(U_bar, axis=-1)  # (nl, inputs, blocks)
    Ymat = np.stack(Y_bar, axis=-1)  # (nl, outputs, blocks)
    cond = np.linalg.cond(Umat)
    if np.any(~np.isfinite(cond)) or np.median(cond) > 1e8:
        raise ValueError("the block input matrix is singular: the recorded forces do not carry the Hadamard pattern")
    H = np.linalg.solve(np.swapaxes(Umat, 1, 2), np.swapaxes(Ymat, 1, 2)).swapaxes(1, 2)
    # Output-error noise Y - H U on the neighbouring bins (in closed loop U there is noise too);
    # V[r] the noise variance of block r's mean at each line and output.
    V_blocks = []
    for piece in pieces:
        v: Any = 0.0
        for w, nu_, ny_ in piece:
            d = ny_ - np.einsum("fij,fkj->fki", H, nu_)
            v = v + w ** 2 * np.mean(np.abs(d) ** 2, axis=1)
        V_blocks.append(v)
    V = np.stack(V_blocks)  # (blocks, nl, outputs)
    Uinv = np.linalg.inv(Umat)  # (nl, blocks, inputs)
    H_std = np.sqrt(np.einsum("frj,rfi->fij", np.abs(Uinv) ** 2, V))
    sigma2 = V.mean(axis=0)
    dof = float(n_noise)
    Pyy = np.mean([np.abs(yb) ** 2 for yb in Y_bar], axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        mult = np.clip(np.where(Pyy > 0, 1.0 - sigma2 / Pyy, 0.0), 0.0, 1.0)
    U_all = np.mean([np.abs(ub) ** 2 for ub in U_bar], axis=0)
    # Per-period equivalents for the PSDs: a block mean of Ms periods has 1/Ms of the noise.
    sigma2_period, Uall_period = sigma2 * Ms, U_all
    scale = 2.0 / (sample_rate_hz * P)  # one-sided PSD of a boxcar DFT
    return FrfEstimate(
        freqs_hz=freqs, H=H, coherence=np.repeat(mult[:, :, None], 4, axis=2), multiple_coherence=mult,
        n_averages=dof + 4.0, H_std=H_std, input_names=tuple(input_names), output_names=tuple(output_names),
        output_kind="actuator_accel", sample_rate_hz=float(sample_rate_hz), noise_psd=scale * sigma2_period,
        input_psd=scale * Uall_period, n_inputs_rank=4, nperseg=P, window="boxcar",
        line_spectrum=True,
    )
