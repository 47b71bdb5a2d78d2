"""``actuator_lag``: coil inductance / amplifier bandwidth, a first-order lag of every force."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np

from avis.plant.effects.registry import EffectBase, ParamSpec, SchemaField, lag_report, register
from avis.plant.effects.terms import FrfTerms, SimTerms
from avis.plant.effects.validate import positive


@register
@dataclass(frozen=True)
class ActuatorLag(EffectBase):
    """Coil inductance / amplifier bandwidth: every actuator's force is the command through a
    first-order low-pass 1 / (1 + s / (2 pi corner_hz))."""

    corner_hz: float
    name: ClassVar[str] = "actuator_lag"
    rank: ClassVar[int] = 50
    main: ClassVar[str] = "corner_hz"
    null: ClassVar[dict[str, float]] = {"corner_hz": math.inf}
    signature: ClassVar[str] = "magnitude rolls off and phase lags towards high frequency (first order)"
    standard: ClassVar[dict[str, float]] = {"corner_hz": 1500.0}
    schema: ClassVar[dict[str, SchemaField]] = {"corner_hz": SchemaField("float", "first-order corner [Hz]", gt=0)}
    schema_doc: ClassVar[str] = "force lags the command"
    # Internal: the lag time tau = 1 / (2 pi f_c), null 0 (the corner's null is at infinity).
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("lag_time_s", 0.0, 0.0, 0.02, 1e-4),)

    def __post_init__(self) -> None:
        positive(self.corner_hz, "actuator_lag.corner_hz")

    def simulate(self, terms: SimTerms) -> None:
        """Ask the augmented model for the force lag: ``terms.linear["lag_corner_hz"]``.

        avis.plant.augmented then adds four force states, f' = 2 pi corner_hz (g u - f) (g:
        the actuator gains), and the plate sees f instead of the held command. Physically the
        coil's inductance: with the back-EMF neglected (C_1 = 0, as the seed's identification
        assumes), eqs. (27) and (29) give F = C_2 U_a / (R + s L), a lag with corner R / (2 pi L)
        that the seed's model leaves out (section 4.3 neglects L).

        Parameters
        ----------
        terms : SimTerms
            What the switched-on effects ask of the time-domain simulator (updated in place):
            its ``linear`` mapping (avis.plant.augmented.LinearEffects keywords) gets
            ``lag_corner_hz`` [Hz].
        """
        terms.linear["lag_corner_hz"] = self.corner_hz  # 4 first-order force states

    @classmethod
    def fit_frf(cls, values: Mapping[str, float], channel: int | None, terms: FrfTerms) -> None:
        # All columns times 1 / (1 + j w tau).
        lag = values["lag_time_s"]
        terms.linear["lag_corner_hz"] = 1.0 / (2 * np.pi * lag) if lag > 0 else None

    @classmethod
    def report(cls, values: Mapping[str, float], std: Mapping[str, float]) -> dict[str, dict[str, float]]:
        tau, st = values["lag_time_s"], std.get("lag_time_s", float("nan"))
        return {"corner_hz": lag_report(tau, st), "lag_time_s": {"value": tau, "std": st}}
