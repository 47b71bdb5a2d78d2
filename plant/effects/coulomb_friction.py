"""``coulomb_friction``: dry friction in every actuator (a nonlinear point force)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np

from avis.plant.effects.registry import EffectBase, ParamSpec, SchemaField, register
from avis.plant.effects.terms import LevelTerms
from avis.plant.effects.validate import finite, positive


class FrictionForce:
    """F = -F_c v / sqrt(v^2 + v_s^2) on the four actuator relative velocities v."""

    signals = "actuator_velocity"

    def __init__(self, force_N: float, stick_velocity_m_per_s: float | None):
        self._fc = force_N
        self._given_vs = stick_velocity_m_per_s
        self.stick_velocity_m_per_s = stick_velocity_m_per_s
        self._vs2 = 0.0
        self._limit = math.inf

    def bind(self, h_min_s: float, point_mass_kg: np.ndarray, stiff_limit: float) -> None:
        vs = self._given_vs
        # Default stick band: the velocity change one sub-step of full friction gives the
        # lightest actuator point, so an explicit overshoot lands inside the implicit band.
        self.stick_velocity_m_per_s = vs if vs is not None else max(
            1e-9, self._fc * h_min_s / float(np.min(point_mass_kg)))
        self._vs2 = self.stick_velocity_m_per_s ** 2
        self._limit = stiff_limit

    def forces(self, vals: list[float], w: list[float], dw: list[float]) -> None:
        fc, vs2 = self._fc, self._vs2
        for v in vals:
            r2 = v * v + vs2
            r = math.sqrt(r2)
            w.append(-fc * v / r)
            dw.append(-fc * vs2 / (r2 * r))

    def path_average(self, s0: list[float], s1: list[float], w_stiff: list[float], out: list[float]) -> None:
        # -F_c (sqrt(v1^2 + v_s^2) - sqrt(v0^2 + v_s^2)) / (v1 - v0): the impulse right when the
        # velocity changes sign inside the step (a held force would be wrong by up to 2 F_c h).
        # Channels that start and end inside the stiff stick band (stuck) keep the implicit
        # force: an explicit average there would chatter.
        fc, vs2, limit = self._fc, self._vs2, self._limit
        for v0, v1, ws in zip(s0, s1, w_stiff):
            r0, r1 = math.sqrt(v0 * v0 + vs2), math.sqrt(v1 * v1 + vs2)
            # |w'(v)| = F_c v_s^2 / r^3: large only inside the stick band.
            if fc * vs2 / (r0 * r0 * r0) > limit and fc * vs2 / (r1 * r1 * r1) > limit:
                out.append(ws)
            elif abs(v1 - v0) > 1e-9 * (r0 + r1):
                out.append(-fc * (r1 - r0) / (v1 - v0))
            else:
                out.append(-fc * v0 / r0)

    def truth(self) -> dict[str, float]:
        return {"friction_stick_velocity_m_per_s": self.stick_velocity_m_per_s}  # type: ignore[dict-item]


@register
@dataclass(frozen=True)
class CoulombFriction(EffectBase):
    """Dry friction of ``force_N`` in every actuator, opposing its relative (plate - base)
    velocity. Regularised as F = -force_N v / sqrt(v^2 + v_s^2); ``stick_velocity_m_per_s``
    v_s defaults to the smallest value the integrator resolves without chatter."""

    force_N: float
    stick_velocity_m_per_s: float | None = None
    name: ClassVar[str] = "coulomb_friction"
    rank: ClassVar[int] = 90
    nonlinear: ClassVar[bool] = True
    substepped: ClassVar[bool] = True
    main: ClassVar[str] = "force_N"
    null: ClassVar[dict[str, float]] = {"force_N": 0.0}
    signature: ClassVar[str] = "resonances more damped at low excitation level (dry friction)"
    standard: ClassVar[dict[str, float]] = {"force_N": 0.01}
    schema: ClassVar[dict[str, SchemaField]] = {
        "force_N": SchemaField("float", "dry friction per actuator [N]", ge=0),
        "stick_velocity_m_per_s": SchemaField("float", "regularisation velocity (default: automatic) [m/s]",
                                              required=False, default=None, gt=0, nullable=True)}
    schema_doc: ClassVar[str] = "dry friction in the actuators"
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("force_N", 0.0, 0.0, 100.0, 0.01),)

    def __post_init__(self) -> None:
        if finite(self.force_N, "coulomb_friction.force_N") < 0:
            raise ValueError(f"coulomb_friction.force_N must be >= 0, got {self.force_N!r}")
        if self.stick_velocity_m_per_s is not None:
            positive(self.stick_velocity_m_per_s, "coulomb_friction.stick_velocity_m_per_s")

    def point_force(self) -> FrictionForce:
        return FrictionForce(self.force_N, self.stick_velocity_m_per_s)

    @classmethod
    def fit_level(cls, values: Mapping[str, float], terms: LevelTerms) -> None:
        # Statistical linearisation of F_c sign(v) for Gaussian velocity:
        # E[f v] / E[v^2] = F_c sqrt(2 / pi) / sigma_v, added to the actuator damping.
        if terms.levels is not None:
            sv = np.maximum(terms.levels.actuator_velocity_rms_m_per_s[terms.level], 1e-12)
            terms.actuator_damping_Ns_per_m = terms.base["Da"] + values["force_N"] * math.sqrt(2.0 / math.pi) / sv
