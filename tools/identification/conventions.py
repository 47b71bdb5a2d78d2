"""Channel conventions from the data: a reading with the opposite sign, channels exchanged.

A recording from another acquisition chain may count a sensor positive downwards, wire an
amplifier with the opposite polarity, or number the channels differently. None of that is
physics, and fitted as physics it gives nonsense (a flipped sensor halves the heave sum, which
reads as twice the mass). The collocated accelerance on the mass line tells them apart: above
the rigid-body modes H -> C M^-1 Fu, for collocated sensors the matrix T_a M^-1 T_a^T (seed eqs.
5-12, 21, 24; seed-notes 1), whose sixteen entries have distinct magnitudes and signs
(diagonal 1/m + eta^2/Jxx + xi^2/Jyy, the largest; the entry between actuators across the
diagonal negative).

The check compares the measured mass-line matrix with the model's under every relabelling of
the recorded columns: a permutation and signs of the sensors (rows) and of the actuators
(columns), and a free scale (a mass error is the mass-line check's business, not this one's).
A relabelling that maps the model onto itself (a mirror symmetry of the table, or both every
force and every reading negated) changes nothing the tools compute, so only the simplest of
equivalent relabellings is reported, and only when it explains the data far better than the
recording as labelled.

What it does not catch: sensors and actuators renumbered together by a quarter turn or a
diagonal mirror. The plate is nearly square (L1 = 348, L2 = 300 mm), so that changes the mass
line by only 12-26 %, as much as an error in Jxx or Jyy does; it is left to the parameter update
and the diagnosis, which see it as inertia errors.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

#: The labelled recording must misfit the mass line by more than this (relative rms) ...
MISFIT_AS_RECORDED = 0.3
#: ... and a relabelling must bring it below this fraction of that, to be reported.
IMPROVEMENT = 0.3

_PERMS = np.array(list(itertools.permutations(range(4))))
_SIGNS = np.array(list(itertools.product((1.0, -1.0), repeat=4)))


@dataclass(frozen=True)
class ConventionCheck:
    """Which relabelling of the recorded channels the mass line asks for.

    Attributes
    ----------
    output_order, input_order : tuple of int
        Model sensor i is recorded column ``y{output_order[i] + 1}``; model actuator j is
        ``u{input_order[j] + 1}``.
    output_sign, input_sign : tuple of float
        +1 or -1 per model channel: the recorded column times this sign is the model's.
    misfit_as_recorded, misfit_relabelled : float
        Relative rms misfit of the band-averaged mass-line matrix (scale fitted) [-].
    """

    output_order: tuple[int, ...]
    input_order: tuple[int, ...]
    output_sign: tuple[float, ...]
    input_sign: tuple[float, ...]
    misfit_as_recorded: float
    misfit_relabelled: float

    @property
    def relabelled(self) -> bool:
        """True when the data clearly ask for a relabelling."""
        return (self.misfit_as_recorded > MISFIT_AS_RECORDED
                and self.misfit_relabelled < IMPROVEMENT * self.misfit_as_recorded)

    def describe(self) -> str:
        """What to change, for a person: the columns to negate or rename, and the sidecar key."""
        parts = []
        flips_y = [f"y{self.output_order[i] + 1}" for i in range(4) if self.output_sign[i] < 0]
        flips_u = [f"u{self.input_order[j] + 1}" for j in range(4) if self.input_sign[j] < 0]
        for kind, order in (("y", self.output_order), ("u", self.input_order)):
            moved = [f"recorded {kind}{order[i] + 1} is the model's {kind}{i + 1}" for i in range(4) if order[i] != i]
            if moved:
                what = "sensor" if kind == "y" else "actuator"
                parts.append(", ".join(moved) + f" (the {what} channels are numbered differently from the model's "
                             "seed numbering, eqs. 9-12: rename the columns)")
        flips = flips_y + flips_u
        if flips:
            if (len(flips_u) == 4 and not flips_y) or (len(flips_y) == 4 and not flips_u):
                what = "every force has the opposite sign to the model's (or every reading does)"
            else:
                what = ", ".join(flips) + " read(s) with the opposite sign to the model's (up positive)"
            cal = ", ".join(f"{c}: -1" for c in flips)
            parts.append(f"{what}: add 'calibration: {{{cal}}}' to the sidecar")
        return "; ".join(parts)


def _band_matrix(H: np.ndarray) -> np.ndarray:
    """Real 4 x 4 matrix of the band, the common phase (delay, ADC) removed sign-blind.

    theta(f) = arg(sum H_ij^2) / 2 is the phase every entry shares up to its sign, so
    Re(H e^-i theta) keeps each entry's sign whatever the chain's delay.
    """
    theta = 0.5 * np.angle(np.sum(H ** 2, axis=(1, 2)))
    return np.real(H * np.exp(-1j * theta)[:, None, None]).mean(axis=0)


def _misfits(X: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Scale-free relative misfit of every relabelling, shape (perm_y, sign_y, perm_u, sign_u)."""
    # R[a, s, b, t, i, j] = s_i X[pa_i, pb_j] t_j
    Xp = X[_PERMS[:, None, :, None], _PERMS[None, :, None, :]]  # (py, pu, 4, 4)
    R = (_SIGNS[None, :, None, None, :, None] * Xp[:, None, :, None, :, :]
         * _SIGNS[None, None, None, :, None, :])  # (py, sy, pu, su, 4, 4)
    num = np.einsum("...ij,ij->...", R, M)
    den = np.einsum("...ij,...ij->...", R, R)
    # The scale is a mass ratio: positive. (A free sign would hide every force negated.)
    alpha = np.where(den > 0, np.maximum(num, 0.0) / np.maximum(den, 1e-300), 0.0)
    err = np.einsum("...ij,...ij->...", R, R) * alpha ** 2 - 2 * alpha * num + np.sum(M * M)
    return np.sqrt(np.maximum(err, 0.0) / np.sum(M * M))


def check_conventions(H_measured: np.ndarray, H_model: np.ndarray) -> ConventionCheck:
    """The relabelling of recorded channels that best explains the mass line.

    Parameters
    ----------
    H_measured, H_model : ndarray, complex, shape (nf, 4, 4)
        Measured and model FRFs (outputs y1..y4 x inputs u1..u4) on the mass-line band.

    Returns
    -------
    ConventionCheck
        The simplest relabelling among those within 2 % of the best misfit, and the misfits.
    """
    X, M = _band_matrix(np.asarray(H_measured)), _band_matrix(np.asarray(H_model))
    e = _misfits(X, M)
    ident = (0, 0, 0, 0)  # permutation 0 is the identity, sign pattern 0 all +1
    best = float(e.min())
    near = np.argwhere(e <= best + 0.02)

    def edits(ix: np.ndarray) -> tuple[int, int]:
        py, sy, pu, su = ix
        moved = int(np.sum(_PERMS[py] != np.arange(4)) + np.sum(_PERMS[pu] != np.arange(4)))
        flipped = int(np.sum(_SIGNS[sy] < 0) + np.sum(_SIGNS[su] < 0))
        return moved, flipped

    choice = min(near, key=lambda ix: (edits(ix), float(e[tuple(ix)])))
    if float(e[ident]) <= best + 0.02:
        choice = np.array(ident)
    py, sy, pu, su = (int(v) for v in choice)
    return ConventionCheck(tuple(int(v) for v in _PERMS[py]), tuple(int(v) for v in _PERMS[pu]),
                           tuple(float(v) for v in _SIGNS[sy]), tuple(float(v) for v in _SIGNS[su]),
                           float(e[ident]), float(e[py, sy, pu, su]))
