"""Plots shared by the commands (matplotlib, headless Agg backend)."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib.pyplot as plt
import numpy as np


def plot_transmissibility(freqs_hz: np.ndarray, curves: Mapping[str, np.ndarray | tuple[np.ndarray, np.ndarray]],
                          path: str | Path,
                          title: str = "Transmissibility") -> Path:
    """Magnitude of one or more transmissibility curves in dB over log frequency (seed Fig. 13).

    Parameters
    ----------
    freqs_hz : ndarray
        Frequencies [Hz].
    curves : mapping
        Label -> complex (or magnitude) transmissibility at ``freqs_hz``, or a pair
        ``(freqs_hz, values)`` for a curve on its own grid (a model on a fine grid beside
        measurements on the coarse Welch grid, whose lines miss a sharp peak).
    path : str or Path
        PNG to write.
    """
    fig, ax = plt.subplots(figsize=(8, 4.8), dpi=110)
    for label, values in curves.items():
        fx = freqs_hz
        if isinstance(values, tuple):
            fx, values = values
        ax.semilogx(fx, 20 * np.log10(np.abs(values)), label=label, linewidth=1.6)
    ax.axhline(0.0, color="0.5", linewidth=0.8, linestyle=":")
    ax.set_xlim(freqs_hz[0], freqs_hz[-1])
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("transmissibility 4 z_c / sum(d_i) [dB]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
