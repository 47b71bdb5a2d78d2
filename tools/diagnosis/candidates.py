"""Candidate models of the diagnosis and their fits: what a candidate is, how it is scored.

A *candidate* is the nominal table with some layer-1 parameters free plus zero or more
effects of :mod:`avis.tools.diagnosis.effects`; a :class:`Fit` is one fitted to the data
(:class:`avis.tools.diagnosis.select.Problem`), with its held-out chi^2. The score test's
algebra (:func:`_projected_reduction`) lives here too.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from avis.plant.effects import measurement_names
from avis.tools.diagnosis.effects import FIT_MODELS, EffectInstance

def param_prefix(name: str, channel: int | None) -> str:
    """Prefix of an effect's variable names (and Fit.std keys): ``name[ch].`` or ``name.``."""
    return f"{name}[{channel}]." if channel else f"{name}."


@dataclass(frozen=True)
class Candidate:
    """Free layer-1 parameters plus effects (name, channel)."""

    base: tuple[str, ...]
    effects: tuple[tuple[str, int | None], ...] = ()

    @property
    def n_params(self) -> int:
        return len(self.base) + sum(len(FIT_MODELS[n].params) for n, _ in self.effects)

    def with_effect(self, name: str, channel: int | None) -> "Candidate":
        return Candidate(self.base, self.effects + ((name, channel),))


@dataclass
class Fit:
    """A fitted candidate.

    Attributes
    ----------
    candidate : Candidate
    x : ndarray
        Optimiser variables (scaled).
    base : dict
        Layer-1 parameter values [SI].
    effects : list of EffectInstance
    std : dict
        Standard deviations of the layer-1 (key as BASE_KEYS) and effect parameters.
    chi2 : float
        chi^2 on the data it was fitted to.
    heldout_chi2 : float
        Sum over the two folds of chi^2 on the half not used for that fold's fit (nan if the
        candidate was only fitted on all data).
    """

    candidate: Candidate
    x: np.ndarray
    base: dict[str, float]
    effects: list[EffectInstance]
    std: dict[str, float] = field(default_factory=dict)
    chi2: float = float("nan")
    heldout_chi2: float = float("nan")
    fold_x: list[np.ndarray] = field(default_factory=list)

    def score(self, penalty_per_param: float) -> float:
        """Held-out chi^2 plus the parameter penalty (lower is better)."""
        return self.heldout_chi2 + penalty_per_param * self.candidate.n_params


_LAST_QR: list[tuple[np.ndarray, np.ndarray]] = []


def _orthonormal(Jc: np.ndarray) -> np.ndarray:
    """Q of the QR decomposition of Jc, reused while the same array comes back: a selection
    round scores every candidate against one current model's Jacobian (tens of calls), and the
    decomposition of its tall matrix costs more than the projection. The array itself is kept
    with its Q, so an identity match is the same data."""
    if _LAST_QR and _LAST_QR[0][0] is Jc:
        return _LAST_QR[0][1]
    Q, _ = np.linalg.qr(Jc)
    _LAST_QR[:] = [(Jc, Q)]
    return Q


def _projected_reduction(r: np.ndarray, Jc: np.ndarray, Je: np.ndarray, with_step: bool = False):
    """chi^2 reduction r^T P Je (Je^T P Je)^-1 Je^T P r with P projecting off Jc's span.

    With ``with_step`` also the Gauss-Newton step of the effect's parameters (in units of the
    columns' finite-difference steps), which starts the fit near the answer.
    """
    if Jc.shape[1]:
        Q = _orthonormal(Jc)
        Je = Je - Q @ (Q.T @ Je)
        r = r - Q @ (Q.T @ r)
    g = Je.T @ r
    G = Je.T @ Je
    try:
        step = np.linalg.lstsq(G, g, rcond=1e-10)[0]
        red = float(g @ step)
    except np.linalg.LinAlgError:
        step, red = np.zeros(Je.shape[1]), 0.0
    return (red, step) if with_step else red


def all_single_effects() -> list[tuple[str, int | None]]:
    """Every physics effect of the library once, per-channel effects once per channel (the
    measurement chain's effects are fitted before, in layer 0)."""
    out: list[tuple[str, int | None]] = []
    for name, spec in FIT_MODELS.items():
        if name in measurement_names():
            continue
        if spec.per_channel:
            out += [(name, ch) for ch in range(1, 5)]
        else:
            out.append((name, None))
    return out
