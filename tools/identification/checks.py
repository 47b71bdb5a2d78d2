"""The checks model updating passes before and after a fit: enough data, never worse, usable.

* :func:`require_enough_data(frf, p0, band_hz)` refuses FRFs too coarse or too few to resolve
  the modes in the band (the seed's rigid-body modes are lightly damped: half-power bandwidth
  2 zeta f of about 0.6-0.9 Hz): the line spacing must be at most half the narrowest
  bandwidth (one bandwidth for a leakage-free periodic estimate), and the estimate needs at least :data:`MIN_AVERAGES` averages. A 2 s recording
  gives 4 Hz lines, which bias k by tens of per cent with a small-looking std.
* :func:`failed_checks(result) -> list[str]`: why a result must not be written to a payload
  file (kept the start because the update made the misfit worse, did not converge, is not
  identifiable, or leaves chi^2 per degree of freedom above :data:`MAX_CHI2`, 3 x the noise
  in rms).
"""
from __future__ import annotations

import math

import numpy as np

from avis.plant import TableParameters, modes

#: Averages an H1 estimate needs before its coherence-based weights mean anything.
MIN_AVERAGES = 4.0
#: chi^2 per degree of freedom above which the model does not explain the data (3 x noise rms).
MAX_CHI2 = 9.0


def require_enough_data(frf, p0: TableParameters, band_hz: tuple[float, float] | None) -> None:
    """Raise ValueError, saying why and how long to record, when the FRFs cannot carry the fit."""
    lo, hi = band_hz if band_hz is not None else (0.0, math.inf)
    in_band = [m for m in modes(p0) if lo <= m.damped_hz <= hi]
    if frf.sample_rate_hz is None or not in_band or frf.freqs_hz.size < 2:
        return  # analyser data (resolution chosen by the analyser) or no mode to resolve
    df = float(frf.freqs_hz[1] - frf.freqs_hz[0])
    bw = min(2.0 * m.damping_ratio * m.undamped_hz for m in in_band)
    # A Welch estimate smears each line over its neighbours (the window's leakage), which biases
    # a resonance unless the lines are at most half its bandwidth apart. A periodic excitation
    # measured over whole periods has no leakage at its lines: one line per bandwidth suffices
    # to sample the peak.
    need_df = bw if getattr(frf, "line_spectrum", False) else bw / 2.0
    problems = []
    if df > need_df:
        problems.append(f"its lines are {df:.3g} Hz apart, the modes' narrowest half-power bandwidth is {bw:.2g} Hz "
                        f"(lines at most {need_df:.2g} Hz apart are needed)")
    if frf.n_averages < MIN_AVERAGES:
        problems.append(f"it gives {frf.n_averages:.1f} averages (at least {MIN_AVERAGES:g} are needed)")
    if problems:
        seg = 2 ** math.ceil(math.log2(frf.sample_rate_hz / need_df)) / frf.sample_rate_hz
        need_s = seg * (8 + 1) / 2  # 8 Hann segments at 50 % overlap
        raise ValueError("recording too short to update the parameters: " + "; ".join(problems)
                         + f". Record at least {need_s:.0f} s.")


def failed_checks(result) -> list[str]:
    """Reasons a model-updating result must not be used to write a payload file (empty: fine)."""
    out = []
    if result.kept_start:
        out.append("the update made the misfit worse, so the starting values were kept")
    if not result.fit.success:
        out.append(f"the fit did not converge ({result.fit.message})")
    if not result.fit.identifiable:
        out.append("the parameters are not identifiable from these data (rank-deficient Jacobian)")
    if np.isfinite(result.chi2_after) and result.chi2_after > MAX_CHI2:
        out.append(f"chi^2 per degree of freedom after the fit is {result.chi2_after:.3g} (> {MAX_CHI2:g}): the model "
                   "does not explain the data (wrong sampling convention or timing offset, or missing physics: "
                   "run avis diagnose)")
    return out
