"""``actuator_saturation``: the amplifier or coil clips the delivered force."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np

from avis.plant.effects.registry import EffectBase, ParamSpec, inverse_report, register
from avis.plant.effects.terms import LevelTerms, SimTerms
from avis.plant.effects.validate import positive


@register
@dataclass(frozen=True)
class ActuatorSaturation(EffectBase):
    """The amplifier or coil clips the delivered force of every actuator at +-``force_N``
    (the recorded command is what was asked for)."""

    force_N: float
    name: ClassVar[str] = "actuator_saturation"
    rank: ClassVar[int] = 110
    nonlinear: ClassVar[bool] = True
    main: ClassVar[str] = "force_N"
    null: ClassVar[dict[str, float]] = {"force_N": math.inf}
    signature: ClassVar[str] = "every column loses gain at the highest excitation levels (the force clips)"
    standard: ClassVar[dict[str, float]] = {"force_N": 4.0}  # 2 x the top level's rms: ~5 % of the force clipped there
    # Internal: the inverse clip level, null 0.
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("inv_force_per_N", 0.0, 0.0, 20.0, 0.01),)

    @classmethod
    def score_grid(cls, sample_rate_hz: float, force_rms_N: np.ndarray) -> list[tuple[dict[str, float],
                                                                                      dict[str, float]]]:
        # Every derivative of erf(1 / (sqrt 2 sigma x)) vanishes at x = 0: score finite steps to
        # clip levels of 1..5 times the top level's rms force instead.
        top = float(np.max(force_rms_N))
        return [({"inv_force_per_N": 1.0 / (mult * top)},) * 2 for mult in (1.0, 1.5, 2.0, 3.0, 5.0)]

    def __post_init__(self) -> None:
        positive(self.force_N, "actuator_saturation.force_N")

    def simulate(self, terms: SimTerms) -> None:
        """Lower the clip of the delivered force: ``terms.force_limit_N``.

        The simulated plant clips every held force at the smaller of this and the amplifier's
        limit (SimSettings.saturation_N, else the payload's ``actuators.force_limit_N``); no
        sub-steps: the clipped force is constant over each interval.

        Parameters
        ----------
        terms : SimTerms
            What the switched-on effects ask of the time-domain simulator (updated in place):
            ``force_limit_N`` [N] becomes at most ``force_N``.
        """
        # A clip of the held force (no sub-steps): below the configured limit it wins.
        terms.force_limit_N = min(terms.force_limit_N, self.force_N)

    @classmethod
    def fit_level(cls, values: Mapping[str, float], terms: LevelTerms) -> None:
        # Statistical linearisation of a clip at +-F for a Gaussian command of rms sigma:
        # E[f(u) u] / E[u^2] = erf(F / (sqrt 2 sigma)) (every column, per level).
        if terms.levels is not None:
            inv_f = values["inv_force_per_N"]
            frms = terms.levels.force_rms_N
            sig = max(float(frms[min(terms.level, frms.size - 1)]), 1e-12)
            terms.gains.append(math.erf(1.0 / (math.sqrt(2.0) * sig * inv_f)) if inv_f > 0 else 1.0)

    @classmethod
    def report(cls, values: Mapping[str, float], std: Mapping[str, float]) -> dict[str, dict[str, float]]:
        return {"force_N": inverse_report(values["inv_force_per_N"], std.get("inv_force_per_N", float("nan")))}
