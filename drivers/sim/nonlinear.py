"""The simulated plant's nonlinear path: point-force laws (cubic springs, dry friction, ...) in sub-steps.

The substepped effects of the registry (avis.plant.effects; their ``point_force`` hook gives the
law, e.g. ``cubic_stiffness``, ``coulomb_friction``) integrate with
``settings.substeps`` predictor-corrector steps per sample: the linear part exactly (the step
maps of :mod:`avis.drivers.sim.step_map`); the nonlinear point forces predicted (held
explicitly, or linearly implicit where they feed back strongly, the friction's stick band) and
then averaged along the predicted path with their exact antiderivatives, which is second order
for the cubic spring and gets the friction impulse right when a velocity changes sign inside a
step; stuck channels keep the implicit force, so sticking does not chatter. Against scipy's
LSODA on the same continuous model (tests) the error on the effect itself is 1.4e-4 (cubic)
and 1.6e-3 (friction) at the default 2 sub-steps. Readings: the mean of each signal over the
interval (integrating ADC, from the signals' time integrals) or, for ``adc: point``, the
signal at the sample instant with the held force and the nonlinear forces of that instant
fed through (y = C x + D [f; a; g], the same check against LSODA).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from avis.plant.effects import EFFECTS
from avis.plant.effects.terms import SIGNAL_ROWS, PointForce

from avis.drivers.sim.model import IN_A, IN_F, IN_G
from avis.drivers.sim.settings import SimSettings
from avis.drivers.sim.step_map import Segment, StepMap

#: Below this |w'| * |dS/dw| a nonlinear sub-step is taken explicitly (the forces' own feedback
#: within one sub-step is under 2 %); above it, linearly implicit (the stiff friction band).
EXPLICIT_BELOW = 0.02
#: Above this, a friction channel is inside its stiff stick band and keeps the implicit force.
STIFF_ABOVE = 0.5


def _solve(A_flat: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve A x = b for A given row-major flat: Cramer's rule for 3x3 (5x faster than
    numpy.linalg.solve at this size), numpy for larger systems."""
    if A_flat.shape[0] != 9:
        k = int(round(np.sqrt(A_flat.shape[0])))
        return np.linalg.solve(A_flat.reshape(k, k), b)
    a11, a12, a13, a21, a22, a23, a31, a32, a33 = A_flat.tolist()
    b1, b2, b3 = b.tolist()
    c11, c12, c13 = a22 * a33 - a23 * a32, a23 * a31 - a21 * a33, a21 * a32 - a22 * a31
    det = a11 * c11 + a12 * c12 + a13 * c13
    x1 = (b1 * c11 + a12 * (a23 * b3 - b2 * a33) + a13 * (b2 * a32 - a22 * b3)) / det
    x2 = (a11 * (b2 * a33 - a23 * b3) + b1 * c12 + a13 * (a21 * b3 - b2 * a31)) / det
    x3 = (a11 * (a22 * b3 - b2 * a32) + a12 * (b2 * a31 - a21 * b3) + b1 * c13) / det
    return np.array((x1, x2, x3))


class NonlinearPath:
    """Sub-stepped predictor-corrector integration of the nonlinear point forces."""

    def __init__(self, step_map: StepMap, settings: SimSettings, segments: Sequence[Segment], S8: np.ndarray,
                 rate_hz: float):
        s, mdl = settings, step_map.model
        self._S8, self.rate_hz = S8, float(rate_hz)
        #: Point ADC: the readings are the signals at the sample instant (just before the next
        #: force acts) instead of their mean over the interval just ended.
        self._point = s.adc == "point"
        # The force laws of the substepped effects, in registry order (the signal channels of
        # C_nl they read: spring deflections 0..3, actuator velocities 4..7).
        rank = list(EFFECTS)
        self._laws: list[PointForce] = []
        for e in sorted((e for e in s.effects if e.substepped), key=lambda e: rank.index(e.name)):
            law = e.point_force()
            if law is None:
                raise TypeError(f"effect {e.name} is substepped but gives no point_force")
            self._laws.append(law)
        chans: list[int] = []
        self._slices: list[tuple[PointForce, int, int]] = []
        for law in self._laws:
            rows = SIGNAL_ROWS[law.signals]
            self._slices.append((law, len(chans), len(chans) + len(rows)))
            chans.extend(rows)
        self._nl_chans = np.array(chans)
        n, nq = step_map.n, mdl.n_q
        C_act = mdl.C_nl[self._nl_chans]
        # Point forces act on the plate only through the nq generalised forces g = Tt w
        # (eq. 19): B_w = B_g Tt. The implicit solve is then nq x nq instead of m x m.
        # The point maps are in C_nl: deflections Ts q (spring rows), velocities Ta q' (actuator rows).
        pts = np.array([C_act[i, 0:nq] if c < 4 else C_act[i, nq:2 * nq] for i, c in enumerate(chans)])
        Tt = pts.T
        Bw = mdl.B[:, IN_G][:, self._nl_chans]
        B_g = Bw @ np.linalg.pinv(Tt)
        if not np.allclose(B_g @ Tt, Bw, rtol=1e-9, atol=1e-12 * np.abs(Bw).max()):
            raise AssertionError("nonlinear forces do not factor through the generalised forces")
        self._Tt = Tt
        self._subs = []
        h_min = 1.0
        g0_norm = 0.0
        for a0, a1, which in segments:
            for j in range(s.substeps):
                b0 = a0 + (a1 - a0) * j / s.substeps
                b1 = a0 + (a1 - a0) * (j + 1) / s.substeps
                Phi, G0, G1 = step_map.matrices(b1 - b0)
                Lj = step_map.segment(b0, b1, which, Phi, G0, G1)
                P = G0[:, IN_G][:, self._nl_chans] @ np.linalg.pinv(Tt)  # generalised force held over h
                U = C_act @ P
                LL = np.vstack([Lj, C_act @ Lj])  # -> [x_lin; s_lin]
                PU = np.vstack([P, U])
                # Tt diag(w') U = sum_c w'_c outer(Tt[:, c], U[c]): one dot product per step.
                O = np.einsum("kc,cl->ckl", Tt, U).reshape(len(chans), nq * nq)
                self._subs.append((LL, PU, U, O, PU @ Tt))
                # Row-sum norm of s-response to the point forces over one sub-step: with
                # |w'| times it small, an explicit step is as good as the implicit one.
                g0_norm = max(g0_norm, float(np.abs(U @ Tt).sum(axis=1).max()))
                h_min = min(h_min, (b1 - b0) * step_map.period_s)
        self._g0_norm = g0_norm
        # The stiffness above which a channel counts as stuck (implicit force), and the laws'
        # constants that depend on the sub-steps (friction's default stick band).
        self._stiff_limit = STIFF_ABOVE / g0_norm if g0_norm > 0 else math.inf
        for law in self._laws:
            law.bind(h_min, mdl.point_mass_kg, self._stiff_limit)
        self._sig = np.zeros(len(chans))
        self._r = np.zeros(len(chans))
        self._eye_q = np.eye(nq).ravel()
        self._m_nl = len(chans)
        self._M1 = np.zeros(n + len(chans))
        self._M2 = np.zeros(n + len(chans))
        self._last_w: list[float] = [0.0] * len(chans)
        self._s8 = np.zeros(8)
        self._n = step_map.n
        if self._point:
            # y = C x + D [f; a; g]: the held force, the floor sample and the nonlinear point
            # forces at the instant all reach the accelerations directly (eq. 19's M^-1 terms).
            sl = step_map.slots
            self._C8 = np.vstack([mdl.C_y, mdl.C_b])
            D8 = np.vstack([mdl.D_y, mdl.D_b])
            self._D8_fa = D8[:, np.r_[IN_F, IN_A]]
            self._fa = np.r_[sl["new"], sl["a1"]]
            self._D8_w = D8[:, IN_G][:, self._nl_chans]


    def _forces(self, vals: list[float]) -> tuple[list[float], list[float], float]:
        """Nonlinear point forces on the plate at the signals ``vals``, their derivatives w.r.t.
        the signals and the largest |derivative| (plain Python on m <= 8 values beats numpy's
        call overhead)."""
        w: list[float] = []
        dw: list[float] = []
        for law, a, b in self._slices:
            law.forces(vals[a:b], w, dw)
        return w, dw, max(abs(d) for d in dw)

    def _path_average(self, s0: list[float], s1: list[float], w_stiff: list[float]) -> list[float]:
        """Mean of each nonlinear force along the straight path s0 -> s1 over a sub-step.

        Each law averages from its antiderivative (exact for a linear path: second order for
        the cubic spring, the friction impulse right when a velocity changes sign inside the
        step); channels that stay in a stiff stick band keep the implicit force ``w_stiff``.
        """
        out: list[float] = []
        for law, a, b in self._slices:
            law.path_average(s0[a:b], s1[a:b], w_stiff[a:b], out)
        return out

    def step(self, v: np.ndarray, o8: np.ndarray) -> None:
        """One sample of the nonlinear plant on the step buffer ``v`` (state updated in place,
        readings written to ``o8``), ``substeps`` predictor-corrector sub-steps.

        Predictor: the point forces held at their start value (explicit) or, where they feed
        back strongly within a step (the friction's stick band), linearly implicit:
        (I - Tt w' U) g = Tt (w(s) + w'(s) (s_lin - s)) with s_new = s_lin + U g, g = Tt w.
        Corrector: the forces averaged along the predicted path (:meth:`_path_average`),
        held over the sub-step; second order for smooth forces and for sign changes.
        """
        n, m = self._n, self._m_nl
        sig, r, M1, M2, Tt, eye = self._sig, self._r, self._M1, self._M2, self._Tt, self._eye_q
        for LL, PU, U, O, PG in self._subs:
            s0 = sig.tolist()
            w0, dw0, dmax = self._forces(s0)
            np.dot(LL, v, out=M1)  # [x_lin; s_lin]: the linear step, nonlinear forces off
            if dmax * self._g0_norm < EXPLICIT_BELOW:
                w_pred = w0
                np.dot(PG, w0, out=M2)
            else:
                wd = np.array(w0 + dw0)
                w, dw = wd[:m], wd[m:]
                np.subtract(M1[n:], sig, out=r)
                r *= dw
                r += w
                g = _solve(eye - np.dot(dw, O), np.dot(Tt, r))
                w_pred = (r + dw * (U @ g)).tolist()
                np.dot(PU, g, out=M2)
            M2 += M1
            w_avg = self._path_average(s0, M2[n:].tolist(), w_pred)
            M1 += np.dot(PG, w_avg)
            v[:n] = M1[:n]
            sig[:] = M1[n:]
        self._last_w = w_avg
        if self._point:
            w_end = self._forces(sig.tolist())[0]
            np.dot(self._C8, v[:n], out=o8)
            o8 += self._D8_fa @ v[self._fa] + self._D8_w @ np.array(w_end)
            return
        s8 = np.dot(self._S8, v[:n])
        np.subtract(s8, self._s8, out=o8)
        o8 *= self.rate_hz
        self._s8 = s8

    def reset(self) -> None:
        """Forces, signals and output integrals back to rest."""
        self._last_w = [0.0] * self._m_nl
        self._sig[:] = 0.0
        self._s8[:] = 0.0

    def truth(self) -> dict[str, float]:
        """What the force laws resolved (e.g. friction's regularisation velocity [m/s])."""
        out: dict[str, float] = {}
        for law in self._laws:
            out.update(law.truth())
        return out

    @property
    def last_w(self) -> np.ndarray:
        """The nonlinear point forces held over the last sub-step [N] (cubic spring forces,
        then friction forces, of the effects switched on)."""
        return np.array(self._last_w)
