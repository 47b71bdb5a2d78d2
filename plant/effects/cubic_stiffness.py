"""``cubic_stiffness``: hardening springs (a nonlinear point force on every spring)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np

from avis.plant.effects.registry import EffectBase, ParamSpec, SchemaField, register
from avis.plant.effects.terms import LevelTerms
from avis.plant.effects.validate import finite


class CubicForce:
    """The k3 part of the spring force, -k3 d^3, on the four spring deflections d."""

    signals = "spring_deflection"

    def __init__(self, k3_N_per_m3: float):
        self._k3 = k3_N_per_m3

    def bind(self, h_min_s: float, point_mass_kg: np.ndarray, stiff_limit: float) -> None:
        pass

    def forces(self, vals: list[float], w: list[float], dw: list[float]) -> None:
        k3 = self._k3
        for d in vals:
            w.append(-k3 * d * d * d)  # spring force -(k d + k3 d^3): the k3 part
            dw.append(-3.0 * k3 * d * d)

    def path_average(self, s0: list[float], s1: list[float], w_stiff: list[float], out: list[float]) -> None:
        # Exact for a linear path from the antiderivative: -k3 (d0^3 + d0^2 d1 + d0 d1^2 + d1^3) / 4.
        k3 = self._k3
        for d0, d1 in zip(s0, s1):
            out.append(-k3 * (d0 * d0 * d0 + d0 * d0 * d1 + d0 * d1 * d1 + d1 * d1 * d1) / 4.0)

    def truth(self) -> dict[str, float]:
        return {}


@register
@dataclass(frozen=True)
class CubicStiffness(EffectBase):
    """Hardening springs: each spring's dynamic force is k d + k3 d^3, d its deflection from
    the static working point (where k is the working-point stiffness, seed section 4.2)."""

    k3_N_per_m3: float
    name: ClassVar[str] = "cubic_stiffness"
    rank: ClassVar[int] = 80
    nonlinear: ClassVar[bool] = True
    substepped: ClassVar[bool] = True
    main: ClassVar[str] = "k3_N_per_m3"
    null: ClassVar[dict[str, float]] = {"k3_N_per_m3": 0.0}
    signature: ClassVar[str] = "resonances move up with excitation level (springs harden)"
    standard: ClassVar[dict[str, float]] = {"k3_N_per_m3": 8.0e10}
    schema: ClassVar[dict[str, SchemaField]] = {
        "k3_N_per_m3": SchemaField("float", "cubic spring coefficient [N/m^3]")}
    schema_doc: ClassVar[str] = "hardening springs"
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("k3_N_per_m3", 0.0, -1e13, 1e13, 1e10),)

    def __post_init__(self) -> None:
        finite(self.k3_N_per_m3, "cubic_stiffness.k3_N_per_m3")

    def point_force(self) -> CubicForce:
        return CubicForce(self.k3_N_per_m3)

    @classmethod
    def fit_level(cls, values: Mapping[str, float], terms: LevelTerms) -> None:
        # Statistical linearisation for Gaussian deflection: E[f d] / E[d^2] = 3 k3 sigma_d^2.
        if terms.levels is not None:
            terms.k_springs_N_per_m = terms.k_springs_N_per_m + 3.0 * values["k3_N_per_m3"] \
                * terms.levels.spring_deflection_rms_m[terms.level] ** 2
