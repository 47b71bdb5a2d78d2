"""Plots of controller designs: closed-loop transmissibility (seed Fig. 13) and loop gains."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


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
