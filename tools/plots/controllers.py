"""Plots of controller designs: closed-loop transmissibility (seed Fig. 13) and loop gains."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib.pyplot as plt
import numpy as np


def plot_design_transmissibility(freqs_hz: np.ndarray, curves: Mapping[str, np.ndarray], path: str | Path,
                                 title: str, marks_hz: tuple[float, ...] = (30.0, 100.0),
                                 limit_db: float | None = None) -> Path:
    """Transmissibility 4 z_c / sum(d_i) of the passive table and each controller on one plot.

    Parameters
    ----------
    freqs_hz : ndarray
        Frequencies [Hz].
    curves : mapping
        Label -> complex transmissibility at ``freqs_hz`` (passive first reads best).
    path : str or Path
        PNG to write.
    title : str
    marks_hz : tuple of float
        Frequencies marked with a vertical dotted line (the figures the report quotes).
    limit_db : float, optional
        A horizontal dashed line, e.g. the loop-shaping peak limit.
    """
    fig, ax = plt.subplots(figsize=(8.5, 5.0), dpi=110)
    styles = {"passive": dict(color="0.35", linewidth=2.0, linestyle="--")}
    for label, values in curves.items():
        style = {"linewidth": 1.7, **styles.get(label.split(" ")[0], {})}
        ax.semilogx(freqs_hz, 20 * np.log10(np.abs(values)), label=label, **style)
    ax.axhline(0.0, color="0.5", linewidth=0.8, linestyle=":")
    if limit_db is not None:
        ax.axhline(limit_db, color="tab:red", linewidth=0.8, linestyle="--", alpha=0.6)
        ax.text(freqs_hz[0] * 1.1, limit_db + 0.8, f"+{limit_db:g} dB", color="tab:red", fontsize=8)
    for f in marks_hz:
        ax.axvline(f, color="0.6", linewidth=0.7, linestyle=":")
        ax.text(f * 1.03, ax.get_ylim()[0] + 2, f"{f:g} Hz", color="0.4", fontsize=8, rotation=90, va="bottom")
    ax.set_xlim(freqs_hz[0], freqs_hz[-1])
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("transmissibility 4 z_c / sum(d_i) [dB]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="lower left")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_loop_gains(freqs_hz: np.ndarray, loops: Mapping[str, np.ndarray], path: str | Path, title: str,
                    margins: Mapping[str, tuple[float, float]] | None = None) -> Path:
    """Bode plot of SISO loop transfers L(e^{jwT}) (negative-feedback convention).

    Parameters
    ----------
    freqs_hz : ndarray
        Frequencies [Hz].
    loops : mapping
        Label -> complex loop transfer at ``freqs_hz``.
    path : str or Path
        PNG to write.
    title : str
    margins : mapping, optional
        Label -> (gain margin [dB], phase margin [deg]) shown in the legend.
    """
    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(8.5, 6.4), dpi=110, sharex=True)
    for label, L in loops.items():
        text = label
        if margins and label in margins:
            gm, pm = margins[label]
            text += f"  (GM {gm:.1f} dB, PM {pm:.0f} deg)"
        ax_m.semilogx(freqs_hz, 20 * np.log10(np.abs(L)), linewidth=1.6, label=text)
        ax_p.semilogx(freqs_hz, np.degrees(np.unwrap(np.angle(L))), linewidth=1.6)
    ax_m.axhline(0.0, color="0.4", linewidth=0.8, linestyle="--")
    lo, hi = ax_m.get_ylim()
    ax_m.set_ylim(max(lo, -80.0), max(hi, 10.0))  # Tustin's zero at Nyquist would squash the rest
    for k in (-180, 180):
        ax_p.axhline(k, color="0.4", linewidth=0.8, linestyle="--")
    ax_m.set_ylabel("|L| [dB]")
    ax_p.set_ylabel("phase of L [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_m.set_title(title)
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
        ax.set_xlim(freqs_hz[0], freqs_hz[-1])
    ax_m.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_feedforward_transmissibility(freqs_hz: np.ndarray, payloads: Mapping[str, Mapping[str, np.ndarray]],
                                      path: str | Path, band_hz: tuple[float, float] = (2.0, 8.0),
                                      target_db: float = -10.0) -> Path:
    """One panel per payload: passive, feedback only and feedback + floor feedforward.

    Parameters
    ----------
    freqs_hz : ndarray
    payloads : mapping
        Payload name -> (label -> complex transmissibility at ``freqs_hz``).
    path : str or Path
        PNG to write.
    band_hz, target_db
        The feedforward's target (shaded: <= target_db over band_hz).
    """
    n = len(payloads)
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n, 4.6), dpi=110, sharey=True, squeeze=False)
    colors = {"passive": "0.35", "feedback": "tab:blue", "feedback + feedforward": "tab:green"}
    for ax, (name, curves) in zip(axes[0], payloads.items()):
        for label, values in curves.items():
            ls = "--" if label == "passive" else "-"
            ax.semilogx(freqs_hz, 20 * np.log10(np.abs(values)), ls, label=label, linewidth=1.7,
                        color=colors.get(label.split(" (")[0]))
        ax.fill_between(band_hz, target_db, 40, color="tab:red", alpha=0.08, linewidth=0)
        ax.text(band_hz[0] * 1.05, target_db + 2, f"target <= {target_db:g} dB", color="tab:red", fontsize=8)
        ax.axhline(0.0, color="0.5", linewidth=0.8, linestyle=":")
        ax.set_xlim(freqs_hz[0], freqs_hz[-1])
        ax.set_ylim(-90, 35)
        ax.set_xlabel("frequency [Hz]")
        ax.set_title(name)
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("transmissibility 4 z_c / sum(d_i) [dB]")
    axes[0][0].legend(loc="lower left", fontsize=9)
    fig.suptitle("Floor feedforward on the sampled loop (1 % floor-sensor calibration error)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
