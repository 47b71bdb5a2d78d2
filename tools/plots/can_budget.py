"""Figure of the CAN bus budget (docs/can.md): bus load against loop rate for each layout.

``python -m avis.tools.plots.can_budget docs/can_bus_load.png`` prints the table of
:func:`avis.drivers.can.budget.budget_table` and writes the figure.
"""
from __future__ import annotations

import sys

import matplotlib.pyplot as plt
import numpy as np

from avis.drivers.can.budget import DOC_CASES, budget, budget_table
from avis.drivers.can.protocol import load_layout


def plot_budget(path: str) -> None:
    """Bus load against loop rate for :data:`DOC_CASES`, with the 70 % / 50 % design lines."""
    rates = np.linspace(100, 4000, 400)
    fig, ax = plt.subplots(figsize=(8, 4.8), dpi=120)
    for label, name, floor, data in DOC_CASES:
        b = budget(load_layout(name, floor), data_bitrate=data)
        ax.plot(rates, 100 * b.tick_time_s * rates + 100 * b.periodic_time_per_s, label=label,
                linestyle="-" if name == "classic" else "--")
    ax.axhline(70, color="k", lw=0.8)
    ax.axhline(50, color="k", lw=0.8, ls=":")
    ax.plot([1000], [70], "kv")
    ax.plot([2000], [50], "kv")
    ax.annotate("classic rule: < 70 % at 1 kHz", (1000, 70), (1150, 80), fontsize=8)
    ax.annotate("CAN FD rule: < 50 % at 2 kHz", (2000, 50), (2150, 56), fontsize=8)
    ax.set_xlim(rates[0], rates[-1])
    ax.set_ylim(0, 120)
    ax.set_xlabel("loop rate [Hz]")
    ax.set_ylabel("bus load, worst-case stuffing [%]")
    ax.set_title("CAN bus load of the avis layouts (config/avis.dbc)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    print(budget_table())
    if argv:
        plot_budget(argv[0])
        print(f"wrote {argv[0]}")
    return 0


if __name__ == "__main__":  # pragma: no cover - documentation helper
    sys.exit(main())
