"""Modal properties of the table: natural frequencies, damping ratios, mode shapes."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from avis.plant.model import build_matrices
from avis.plant.parameters import TableParameters
from avis.plant.statespace import state_space

MODE_NAMES = ("heave", "pitch_x", "roll_y")


@dataclass(frozen=True)
class Mode:
    """One rigid-body mode.

    Attributes
    ----------
    name : str
        ``heave``, ``pitch_x`` or ``roll_y`` by the largest (mass-normalised) participation.
    undamped_hz : float
        Undamped natural frequency from K phi = w^2 M phi [Hz].
    damped_hz : float
        Damped natural frequency |Im(lambda)| / 2 pi [Hz].
    damping_ratio : float
        -Re(lambda) / |lambda|.
    shape : tuple of float
        Mass-normalised mode shape in [z_c, phi_x, phi_y].
    """

    name: str
    undamped_hz: float
    damped_hz: float
    damping_ratio: float
    shape: tuple[float, float, float]


def modes(p: TableParameters) -> list[Mode]:
    """The three rigid-body modes, sorted by frequency.

    Parameters
    ----------
    p : TableParameters
        The table model; its matrices of eq. (20) give the undamped modes (K phi = w^2 M phi)
        and its state space (eq. 35) the damped ones.

    Returns
    -------
    list of Mode
        Three modes by increasing undamped frequency, each named after the coordinate that
        dominates its kinetic energy.
    """
    m = build_matrices(p)
    w2, phi = scipy.linalg.eigh(m.K, m.M)
    lam = np.linalg.eigvals(state_space(p).A)
    lam = lam[np.imag(lam) >= 0]
    lam = lam[np.argsort(np.abs(lam))]
    out = []
    # Name modes by which coordinate dominates their kinetic energy.
    used: set[int] = set()
    for i in np.argsort(w2):
        vec = phi[:, i]
        energy = vec * (m.M @ vec)
        order = [j for j in np.argsort(-np.abs(energy)) if j not in used]
        used.add(order[0])
        l = lam[i] if len(lam) == 3 else lam[min(i, len(lam) - 1)]
        out.append(
            Mode(
                name=MODE_NAMES[order[0]],
                undamped_hz=float(np.sqrt(w2[i]) / (2 * np.pi)),
                damped_hz=float(abs(l.imag) / (2 * np.pi)),
                damping_ratio=float(-l.real / abs(l)),
                shape=tuple(float(v) for v in vec),  # type: ignore[arg-type]
            )
        )
    return out
