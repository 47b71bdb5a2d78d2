"""Where the model and the measurement disagree: by FRF pair, sensor combination, band, level.

Every number here is a ratio to the noise floor estimated from the data itself: the residual
dH = H_meas - H_model is divided by the standard deviation the H1 estimate has at that line
(:mod:`avis.tools.diagnosis.data`), so 1.0 means "as close as the noise allows" and 3.0 means
three times the noise. Combinations of the four collocated sensors (seed notes item 5):

* ``heave``, ``pitch``, ``roll``: the rigid-body coordinates z_c, phi_x, phi_y from the
  least-squares fit of the four readings (eqs. 1-3 generalised to the actuator points);
* ``twist``: y1 - y2 + y3 - y4 (normalised), the motion a rigid plate cannot make (eq. 4).

The combination's noise is R G_nn R^H, not the sum of the sensors' noise: floor motion is
rigid-body motion, so the twist is far quieter than any single sensor and shows a small
flexible mode or gain error clearly.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from avis.plant import actuator_points_m, sensor_to_generalized, twist_residual_vector

COMBINATIONS = ("heave", "pitch", "roll", "twist")
#: Band edges [Hz] for the localisation (roughly: below the modes, the modes, above, the
#: mass line in three parts).
BAND_EDGES_HZ = (0.0, 4.0, 8.0, 16.0, 40.0, 100.0, 250.0, 500.0, 1000.0)


@dataclass(frozen=True)
class Localisation:
    """Noise-normalised residual power (chi^2 / expected) on several partitions.

    Attributes
    ----------
    freqs_hz : ndarray, shape (nf,)
    combination_lines : ndarray, shape (4, nf)
        chi^2 / expected per line for heave, pitch, roll, twist (all levels, halves, inputs).
    pair_ratio : ndarray, shape (4, 4)
        chi^2 / expected per FRF y_i / u_j over all lines.
    combination_band : ndarray, shape (4, n_bands)
    level_ratio : ndarray, shape (L,)
    bands_hz : list of (lo, hi)
    combination_band_level : ndarray, shape (L, 4, n_bands)
        The combination and band partition per excitation level.
    """

    freqs_hz: np.ndarray
    combination_lines: np.ndarray
    pair_ratio: np.ndarray
    combination_band: np.ndarray
    level_ratio: np.ndarray
    bands_hz: list[tuple[float, float]]
    combination_band_level: np.ndarray | None = None


def combination_matrix(table) -> np.ndarray:
    """Rows heave, pitch, roll (rigid fit) and the unit twist vector, shape (4, 4)."""
    pts = actuator_points_m(table.L1_m, table.L2_m, table.a_m)
    return np.vstack([sensor_to_generalized(pts), twist_residual_vector(pts)[None, :]])


def localise(problem, Hm: np.ndarray) -> Localisation:
    """Residual of a model's FRFs (shape (L or 1, nf, 4, 4)) on every partition.

    Parameters
    ----------
    problem : avis.tools.diagnosis.select.Problem
    Hm : ndarray
        Model FRFs as returned by ``problem.model``.
    """
    d = problem.data
    f = d.freqs_hz
    Hm5 = (Hm[:, None] if Hm.shape[0] == d.n_levels else Hm[None])
    if Hm5.ndim == 4:
        Hm5 = Hm5[:, None]
    dH = d.H - Hm5  # (L, 2, nf, 4, 4)
    dof = max(d.n_averages - 4.0, 1.0)
    R = combination_matrix(problem.table)
    # Combinations: rows of R dH, whitened on the input side by B and on the output side by the
    # combination's own noise (R G_nn R^H)_cc / (n_d - q).
    RdHB = np.einsum("ci,lhfij,lhfjk->lhfck", R, dH, d.B)
    var_c = np.real(np.einsum("ci,lhfij,cj->lhfc", R, d.noise, R.conj())) / dof
    comb = np.abs(RdHB) ** 2 / np.maximum(var_c[..., None], 1e-300)  # E = 1 per entry
    comb_lines = comb.mean(axis=(0, 1, 4)).T  # (4, nf)
    # Pairs: var(H_ij) = G_nn,ii [G_uu^-1]_jj / (n_d - q).
    inv_uu = np.real(np.einsum("lhfjj->lhfj", np.linalg.inv(d.Suu)))
    var_p = np.real(np.einsum("lhfii->lhfi", d.noise))[..., :, None] * inv_uu[..., None, :] / dof
    pair = np.abs(dH) ** 2 / np.maximum(var_p, 1e-300)
    pair_ratio = pair.mean(axis=(0, 1, 2))
    bands = [(lo, hi) for lo, hi in zip(BAND_EDGES_HZ[:-1], BAND_EDGES_HZ[1:]) if np.any((f >= lo) & (f < hi))]
    comb_band = np.array([[comb_lines[c][(f >= lo) & (f < hi)].mean() for lo, hi in bands] for c in range(4)])
    level_ratio = comb.mean(axis=(1, 2, 3, 4))
    per_level = comb.mean(axis=(1, 4))  # (L, nf, 4)
    cbl = np.array([[[per_level[lev, (f >= lo) & (f < hi), c].mean() for lo, hi in bands] for c in range(4)]
                    for lev in range(per_level.shape[0])])
    return Localisation(f, comb_lines, pair_ratio, comb_band, level_ratio, bands, cbl)


#: The final residual is "not explained" above this many times the noise floor (rms ratio).
UNEXPLAINED_ABOVE = 3.0


def unexplained(loc: Localisation, tried: str, limit: int = 6) -> list[dict]:
    """The contract's ``unexplained`` entries: combination x band cells still above the floor.

    ``ratio_to_noise`` is the rms ratio (sqrt of chi^2 / expected), the scale of
    ``residual.final / residual.noise_floor``; a cell is listed when it exceeds
    :data:`UNEXPLAINED_ABOVE`. ``level`` is ``all`` when every excitation level shows it, else
    the levels that do (1 = lowest). ``tried`` goes into the evidence text.
    """
    out: list[dict[str, Any]] = []
    f = loc.freqs_hz
    ratio = np.sqrt(loc.combination_band)
    for c, b in zip(*np.unravel_index(np.argsort(-ratio, axis=None), ratio.shape)):
        if ratio[c, b] <= UNEXPLAINED_ABOVE or len(out) >= limit:
            break
        lo, hi = loc.bands_hz[b]
        level = "all"
        if loc.combination_band_level is not None:
            per = np.sqrt(loc.combination_band_level[:, c, b])
            hot = [i + 1 for i, r in enumerate(per) if r > UNEXPLAINED_ABOVE]
            if len(hot) < per.size:
                level = "levels " + ", ".join(map(str, hot)) if hot else "none alone"
        band = [float(max(lo, f[0])), float(min(hi, f[-1]))]
        out.append({"where": COMBINATIONS[c], "band_hz": band, "level": level, "ratio_to_noise": float(ratio[c, b]),
                    "evidence": f"the {COMBINATIONS[c]} combination at {band[0]:g}-{band[1]:g} Hz stays "
                                f"{ratio[c, b]:.1f} x the noise (rms) after the final model; {tried}"})
    return out


def mismatch_table(loc: Localisation, threshold: float = 1.3, min_share: float = 0.03,
                   limit: int = 8) -> list[dict]:
    """The contract's ``mismatch`` entries: where the excess over the noise floor sits.

    Each entry is a sensor combination and band whose residual exceeds ``threshold`` times
    the noise power, with ``share`` its part of the total excess over all combinations and
    bands (lines weighted by their number), strongest first.
    """
    f = loc.freqs_hz
    counts = np.array([np.count_nonzero((f >= lo) & (f < hi)) for lo, hi in loc.bands_hz])
    excess = np.maximum(loc.combination_band - 1.0, 0.0) * counts[None, :]
    total = float(excess.sum())
    out: list[dict[str, Any]] = []
    if total <= 0:
        return out
    for c, b in zip(*np.unravel_index(np.argsort(-excess, axis=None), excess.shape)):
        ratio = float(loc.combination_band[c, b])
        share = float(excess[c, b] / total)
        if ratio < threshold or share < min_share or len(out) >= limit:
            continue
        lo, hi = loc.bands_hz[b]
        out.append({"where": COMBINATIONS[c], "band_hz": [float(max(lo, f[0])), float(min(hi, f[-1]))],
                    "share": share, "ratio_to_noise": ratio})
    for lev, r in enumerate(loc.level_ratio):
        if r >= threshold:
            out.append({"where": f"level {lev + 1}", "band_hz": [float(f[0]), float(f[-1])],
                        "share": float(r / loc.level_ratio.sum()), "ratio_to_noise": float(r)})
    return out


def strongest_pairs(loc: Localisation, n: int = 4) -> list[dict]:
    """The FRF pairs with the largest residual ratio, for the report's evidence text."""
    idx = np.argsort(-loc.pair_ratio, axis=None)[:n]
    return [{"pair": f"y{i + 1}/u{j + 1}", "ratio_to_noise": float(loc.pair_ratio[i, j])}
            for i, j in zip(*np.unravel_index(idx, loc.pair_ratio.shape))]
