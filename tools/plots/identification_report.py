"""Plots and the markdown report of ``avis identify`` (measured vs nominal vs updated FRFs).

The figures follow the seed's Fig. 12 (magnitude and phase of measured and modelled transfer
functions) and add what a reader needs to judge the fit: the 95 % confidence band of the
measurement, the coherences and the misfit per FRF before and after updating.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from avis.tools.identification.frf import FrfEstimate

#: Colours: measurement black with a grey band, nominal model orange dashed, updated blue.
STYLE = {
    "measured": dict(color="black", linewidth=1.0),
    "nominal": dict(color="tab:orange", linewidth=1.3, linestyle="--"),
    "updated": dict(color="tab:blue", linewidth=1.3),
}
UNITS = {"actuator_accel": "(m/s^2)/N", "spring_accel": "(m/s^2)/N", "actuator_disp": "m/N", "spring_disp": "m/N"}


def _save(fig, path: str | Path, tight: bool = True) -> Path:
    """Lay out, write the PNG and free the figure."""
    if tight:
        fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def _db(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return 20 * np.log10(np.maximum(np.abs(x), 1e-300))


def _phase_deg(H: np.ndarray) -> np.ndarray:
    """Phase [deg], unwrapped from the top of the band down: the mass line there is measured
    with coherence ~1, so the unwrapping starts from a clean value and the curves do not jump
    at +-180 deg where a noisy low-frequency phase would make them unreadable."""
    ph = np.unwrap(np.angle(H)[::-1], axis=0)[::-1]
    top = ph[-1] if ph.ndim == 1 else ph[-1:]
    # Keep the top of the band within (-180, 180].
    return np.degrees(ph - 2 * np.pi * np.round(top / (2 * np.pi) - 1e-9))


def _phases(H_meas: np.ndarray, models: Mapping[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Phases [deg] of a measurement and its models on one branch: the reference model
    (``updated`` if given) unwrapped from the top of the band, the others and the measurement
    as reference + angle(H / H_ref), so a good fit overlays and noise shows as scatter
    around the model instead of jumps of 360 deg."""
    if not models:
        return _phase_deg(H_meas), {}
    ref_name = "updated" if "updated" in models else next(iter(models))
    ref = models[ref_name]
    ref_ph = _phase_deg(ref)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = lambda H: ref_ph + np.degrees(np.angle(H / ref))  # noqa: E731
        return rel(H_meas), {k: (ref_ph if k == ref_name else rel(H)) for k, H in models.items()}


def _phase_axis(ax) -> None:
    lo, hi = ax.get_ylim()
    ax.yaxis.set_major_locator(matplotlib.ticker.MultipleLocator(90 if hi - lo <= 720 else 180))


def _style(label: str) -> dict:
    return STYLE.get(label, dict(linewidth=1.2))


def _band_floor(lo: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Lower band edge for a dB plot: where the disc holds zero the edge is minus infinity;
    draw it 40 dB under the estimate instead so the plot keeps a readable scale."""
    return np.maximum(lo, 0.01 * np.abs(H))


def _freq_axis(ax, f: np.ndarray) -> None:
    """Log frequency axis with plain tick labels at 1-2-5 steps."""
    ticks = [v for d in (0.1, 1, 10, 100, 1000) for v in (d, 2 * d, 5 * d) if f[0] <= v <= f[-1]]
    ax.set_xscale("log")
    ax.set_xlim(f[0], f[-1])
    ax.set_xticks(ticks, [f"{v:g}" for v in ticks])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())


def _db_limits(ax, curves: Sequence[np.ndarray]) -> None:
    """y limits from the curves themselves (1st to 100th percentile, 5 dB margin)."""
    vals = np.concatenate([_db(c).ravel() for c in curves])
    vals = vals[np.isfinite(vals)]
    if vals.size:
        ax.set_ylim(np.percentile(vals, 1) - 5, vals.max() + 5)


def plot_frf_grid(frf: FrfEstimate, models: Mapping[str, np.ndarray], path: str | Path, quantity: str = "magnitude",
                  title: str = "") -> Path:
    """All FRF pairs in a grid (rows outputs, columns inputs): measured with its 95 % band and
    each model, magnitude in dB or phase in degrees, log frequency.

    Parameters
    ----------
    frf : FrfEstimate
        The measurement; ``models`` are evaluated on ``frf.freqs_hz``.
    models : mapping
        Label -> H (nf, ny, nu), e.g. ``{"nominal": ..., "updated": ...}``.
    quantity : str
        ``magnitude`` or ``phase``.
    """
    f = frf.freqs_hz
    ny, nu = frf.H.shape[1:]
    fig, axes = plt.subplots(ny, nu, figsize=(3.4 * nu + 1, 2.5 * ny + 1), dpi=100, sharex=True, sharey=True,
                             squeeze=False)
    lo, hi = frf.magnitude_band()
    dphi = np.degrees(frf.phase_band_rad())
    unit = UNITS.get(frf.output_kind, "")
    for i in range(ny):
        for j in range(nu):
            ax = axes[i, j]
            if quantity == "magnitude":
                ax.fill_between(f, _db(_band_floor(lo[:, i, j], frf.H[:, i, j])), _db(hi[:, i, j]), color="0.8",
                                linewidth=0, label="95 % band")
                ax.semilogx(f, _db(frf.H[:, i, j]), label="measured", **_style("measured"))
                for label, H in models.items():
                    ax.semilogx(f, _db(H[:, i, j]), label=label, **_style(label))
            else:
                ph, mph = _phases(frf.H[:, i, j], {k: H[:, i, j] for k, H in models.items()})
                ax.fill_between(f, ph - dphi[:, i, j], ph + dphi[:, i, j], color="0.8", linewidth=0, label="95 % band")
                ax.semilogx(f, ph, label="measured", **_style("measured"))
                for label, curve in mph.items():
                    ax.semilogx(f, curve, label=label, **_style(label))
            ax.set_title(f"{frf.input_names[j]} -> {frf.output_names[i]}", fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
            if j == 0:
                ax.set_ylabel(f"|H| [dB re 1 {unit}]" if quantity == "magnitude" else "phase [deg]", fontsize=8)
            if i == ny - 1:
                ax.set_xlabel("frequency [Hz]", fontsize=8)
            ax.tick_params(labelsize=7)
    _freq_axis(axes[0, 0], f)
    if quantity == "magnitude":
        _db_limits(axes[0, 0], [frf.H, *models.values()])
    else:
        _phase_axis(axes[0, 0])
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper right", ncol=len(labels), fontsize=9)
    fig.suptitle(title or f"FRF {quantity}: measured vs models", x=0.02, ha="left", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    return _save(fig, path, tight=False)


def plot_fig12(frf: FrfEstimate, models: Mapping[str, np.ndarray], path: str | Path,
               pairs: Sequence[tuple[int, int]] = ((0, 0), (1, 0), (2, 0), (3, 0)), title: str = "") -> Path:
    """Seed Fig. 12 style: magnitude (top) and phase (bottom) of a few FRFs, one column each
    (default the first column of the transfer matrix: the diagonal g_a and the three
    off-diagonal shapes g_b, g_c, g_d of eq. 34)."""
    f = frf.freqs_hz
    fig, axes = plt.subplots(2, len(pairs), figsize=(4.2 * len(pairs), 6.5), dpi=100, sharex=True, squeeze=False)
    lo, hi = frf.magnitude_band()
    dphi = np.degrees(frf.phase_band_rad())
    unit = UNITS.get(frf.output_kind, "")
    for c, (i, j) in enumerate(pairs):
        am, ap = axes[0, c], axes[1, c]
        am.fill_between(f, _db(_band_floor(lo[:, i, j], frf.H[:, i, j])), _db(hi[:, i, j]), color="0.8", linewidth=0,
                        label="95 % band")
        am.semilogx(f, _db(frf.H[:, i, j]), label="measured", **_style("measured"))
        ph, mph = _phases(frf.H[:, i, j], {k: H[:, i, j] for k, H in models.items()})
        ap.fill_between(f, ph - dphi[:, i, j], ph + dphi[:, i, j], color="0.8", linewidth=0)
        ap.semilogx(f, ph, **_style("measured"))
        for label, H in models.items():
            am.semilogx(f, _db(H[:, i, j]), label=label, **_style(label))
            ap.semilogx(f, mph[label], **_style(label))
        am.set_title(f"{frf.input_names[j]} -> {frf.output_names[i]}")
        _phase_axis(ap)
        ap.set_xlabel("frequency [Hz]")
        for ax in (am, ap):
            ax.grid(True, which="both", alpha=0.3)
            _freq_axis(ax, f)
        _db_limits(am, [frf.H[:, i, j], *(H[:, i, j] for H in models.values())])
    axes[0, 0].set_ylabel(f"amplitude [dB re 1 {unit}]")
    axes[1, 0].set_ylabel("phase [deg]")
    axes[0, 0].legend(fontsize=9)
    fig.suptitle(title or "Amplitude and phase frequency response functions (cf. seed Fig. 12)")
    return _save(fig, path)


def plot_coherence(frf: FrfEstimate, path: str | Path) -> Path:
    """Multiple coherence per output and the ordinary coherence of the collocated pairs."""
    f = frf.freqs_hz
    fig, ax = plt.subplots(figsize=(8, 4.2), dpi=100)
    for i, name in enumerate(frf.output_names):
        ax.semilogx(f, frf.multiple_coherence[:, i], label=f"multiple, {name}", linewidth=1.2)
    n = min(frf.H.shape[1], frf.H.shape[2])
    for i in range(n):
        ax.semilogx(f, frf.coherence[:, i, i], linestyle=":", linewidth=1.0,
                    label=f"ordinary {frf.input_names[i]} -> {frf.output_names[i]}")
    ax.set_ylim(0, 1.02)
    _freq_axis(ax, f)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("coherence [-]")
    ax.set_title(f"Coherence ({frf.n_averages:.1f} effective averages)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=2, loc="lower left")
    return _save(fig, path)


def plot_misfit(before: np.ndarray, after: np.ndarray, path: str | Path, input_names: Sequence[str],
                output_names: Sequence[str]) -> Path:
    """Misfit per FRF pair before and after updating, as two annotated heat maps [%]."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.2), dpi=100)
    vmax = float(np.nanmax(before)) * 100
    for ax, data, label in zip(axes, (before, after), ("nominal model", "updated model")):
        im = ax.imshow(100 * data, cmap="viridis", vmin=0, vmax=vmax)
        for (i, j), v in np.ndenumerate(100 * data):
            ax.text(j, i, f"{v:.1f}", ha="center", va="center", color="white" if v < 0.6 * vmax else "black", fontsize=9)
        ax.set_xticks(range(len(input_names)), input_names)
        ax.set_yticks(range(len(output_names)), output_names)
        ax.set_xlabel("input")
        ax.set_ylabel("output")
        ax.set_title(f"{label}: misfit [%]")
    fig.colorbar(im, ax=axes, shrink=0.8)
    return _save(fig, path, tight=False)


def plot_measured_transmissibility(T: FrfEstimate, models: Mapping[str, np.ndarray], path: str | Path) -> Path:
    """Measured transmissibility 4 z_c / sum(d) with its 95 % band and the model curves (seed Fig. 3 / 13)."""
    f = T.freqs_hz
    lo, hi = T.magnitude_band()
    fig, ax = plt.subplots(figsize=(8, 4.6), dpi=100)
    ax.fill_between(f, _db(_band_floor(lo[:, 0, 0], T.H[:, 0, 0])), _db(hi[:, 0, 0]), color="0.8", linewidth=0,
                    label="95 % band")
    ax.semilogx(f, _db(T.H[:, 0, 0]), label="measured", **_style("measured"))
    for label, H in models.items():
        ax.semilogx(f, _db(H), label=label, **_style(label))
    ax.axhline(0.0, color="0.5", linewidth=0.8, linestyle=":")
    _freq_axis(ax, f)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("transmissibility 4 z_c / sum(d_i) [dB]")
    ax.set_title("Measured passive transmissibility (floor -> plate heave)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return _save(fig, path)
