"""The simulated plant's exact linear step over (parts of) one sample interval, as matrices.

The step works on one named buffer per sample, v = [x, a0, f_old, f_new, a1]: the augmented
state (avis.drivers.sim.model), the floor acceleration at t_n, the two delayed forces held on
the interval (the older one first, for a delay with a fraction of a sample) and the floor at
t_n+1. Over a part [alpha0, alpha1] of the interval the state moves exactly (ZOH force,
first-order-hold floor, :func:`avis.drivers.sim.model.discretize`):

    x(end) = Phi x + G0_f f + G0_a a(start) + G1_a (a(end) - a(start)),

with the floor at fraction alpha equal to (1 - alpha) a0 + alpha a1. :meth:`StepMap.compose`
chains the parts of an interval into one matrix acting on v.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from avis.drivers.sim.model import IN_A, IN_F, AugmentedModel, discretize

#: One part of a sample interval: (start fraction, end fraction, which force slot is held).
Segment = tuple[float, float, str]


def buffer_slots(n_states: int) -> dict[str, slice]:
    """Named slots of the step buffer v (length n_states + 16)."""
    n = n_states
    return {"x": slice(0, n), "a0": slice(n, n + 4), "old": slice(n + 4, n + 8),
            "new": slice(n + 8, n + 12), "a1": slice(n + 12, n + 16)}


def delay_segments(delay_fraction: float) -> list[Segment]:
    """The parts of an interval: the older force for the delay's fraction, then the newer one."""
    f = delay_fraction
    return [(0.0, f, "old"), (f, 1.0, "new")] if f > 0 else [(0.0, 1.0, "new")]


class StepMap:
    """Exact step matrices of one augmented model at one sample period."""

    def __init__(self, model: AugmentedModel, period_s: float):
        self.model = model
        self.period_s = float(period_s)
        self.n = model.n_states
        self.slots = buffer_slots(self.n)

    def matrices(self, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Phi, Gamma0, Gamma1) over ``length`` sample intervals."""
        return discretize(self.model.A, self.model.B, length * self.period_s)

    def segment(self, a0: float, a1: float, which: str, Phi: np.ndarray, G0: np.ndarray,
                G1: np.ndarray) -> np.ndarray:
        """Matrix of x(end) over the part [a0, a1] acting on v, shape (n, n + 16)."""
        n, sl = self.n, self.slots
        S = np.zeros((n, n + 16))
        S[:, sl["x"]] = Phi
        S[:, sl[which]] = G0[:, IN_F]
        # Floor at fraction alpha of the interval: (1 - alpha) a0 + alpha a1 (first-order hold).
        S[:, sl["a0"]] = G0[:, IN_A] * (1 - a0) - G1[:, IN_A] * (a1 - a0)
        S[:, sl["a1"]] = G0[:, IN_A] * a0 + G1[:, IN_A] * (a1 - a0)
        return S

    def compose(self, segments: Sequence[Segment]) -> np.ndarray:
        """x at the end of the parts, as one matrix acting on v, shape (n, n + 16)."""
        n = self.n
        L = np.eye(n + 16)[:n]
        for a0, a1, which in segments:
            if a1 - a0 <= 0:
                continue
            S = self.segment(a0, a1, which, *self.matrices(a1 - a0))
            # x_end = S_x x_start + S_rest v_rest, with x_start = L v.
            L = S[:, :n] @ L + np.hstack([np.zeros((n, n)), S[:, n:]])
        return L
