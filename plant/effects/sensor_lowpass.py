"""``sensor_lowpass``: an anti-aliasing or decimation filter in the sensor chain."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np

from avis.plant.effects.registry import EffectBase, ParamSpec, lag_report, register
from avis.plant.effects.terms import FrfTerms, SimTerms
from avis.plant.effects.validate import positive


@register
@dataclass(frozen=True)
class SensorLowpass(EffectBase):
    """An anti-aliasing or decimation filter in the sensor chain: Butterworth low-pass of
    ``order`` (2..8) at ``corner_hz`` on every accelerometer signal before the converter."""

    corner_hz: float
    order: int
    name: ClassVar[str] = "sensor_lowpass"
    rank: ClassVar[int] = 140
    acquisition: ClassVar[bool] = True
    measurement: ClassVar[bool] = True
    main: ClassVar[str] = "corner_hz"
    null: ClassVar[dict[str, float]] = {"corner_hz": math.inf}
    signature: ClassVar[str] = "magnitude falls and phase lags towards Nyquist on every FRF (a filter of order >= 2)"
    # Internal: the lag time 1 / (2 pi f_c), null 0; the order is the chain's (default 4).
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("lag_s", 0.0, 0.0, 0.01, 2e-6),)

    def __post_init__(self) -> None:
        positive(self.corner_hz, "sensor_lowpass.corner_hz")
        if isinstance(self.order, bool) or int(self.order) != self.order or not 2 <= int(self.order) <= 8:
            raise ValueError(f"sensor_lowpass.order must be an integer 2..8, got {self.order!r}")
        object.__setattr__(self, "order", int(self.order))

    def simulate(self, terms: SimTerms) -> None:
        """Ask the augmented model for the anti-aliasing filter: ``terms.linear["lowpass_*"]``.

        avis.plant.augmented then adds Butterworth states on all eight sensor signals (plate
        and floor) and the integrals of the filtered signals, which the integrating ADC reads;
        the truth report's ``measurement`` states the filter too.

        Parameters
        ----------
        terms : SimTerms
            What the switched-on effects ask of the time-domain simulator (updated in place):
            its ``linear`` mapping (avis.plant.augmented.LinearEffects keywords) gets
            ``lowpass_hz`` [Hz] and ``lowpass_order``; ``antialias_hz`` [Hz] and
            ``antialias_order`` are set.
        """
        terms.linear.update(lowpass_hz=self.corner_hz, lowpass_order=self.order)
        terms.antialias_hz, terms.antialias_order = self.corner_hz, self.order

    @classmethod
    def fit_frf(cls, values: Mapping[str, float], channel: int | None, terms: FrfTerms) -> None:
        if values["lag_s"] > 0:
            terms.chain = terms.chain.with_(lowpass_hz=1.0 / (2 * np.pi * values["lag_s"]),
                                            lowpass_order=terms.chain.lowpass_order or 4)

    @classmethod
    def report(cls, values: Mapping[str, float], std: Mapping[str, float]) -> dict[str, dict[str, float]]:
        out = {"corner_hz": lag_report(values["lag_s"], std.get("lag_s", float("nan")))}
        if "order" in values:
            out["order"] = {"value": float(values["order"]), "std": 0.0}
        return out
