"""``time_delay``: transport delay between command and force."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping

from avis.plant.effects.registry import EffectBase, ParamSpec, SchemaField, register
from avis.plant.effects.terms import FrfTerms, SimTerms
from avis.plant.effects.validate import finite


@register
@dataclass(frozen=True)
class TimeDelay(EffectBase):
    """Transport delay ``delay_s`` between command and force (any value, fractions of a sample
    included: discretised exactly by splitting the sample interval, modified z-transform)."""

    delay_s: float
    name: ClassVar[str] = "time_delay"
    rank: ClassVar[int] = 60
    main: ClassVar[str] = "delay_s"
    null: ClassVar[dict[str, float]] = {"delay_s": 0.0}
    signature: ClassVar[str] = "phase lag growing linearly with frequency, magnitude unchanged"
    standard: ClassVar[dict[str, float]] = {"delay_s": 1.5e-4}  # 0.3 samples: the hold is split inside the interval
    schema: ClassVar[dict[str, SchemaField]] = {"delay_s": SchemaField("float", "transport delay [s]", ge=0)}
    schema_doc: ClassVar[str] = "delay between command and force"
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("delay_s", 0.0, 0.0, 0.02, 1e-4),)

    def __post_init__(self) -> None:
        if finite(self.delay_s, "time_delay.delay_s") < 0:
            raise ValueError(f"time_delay.delay_s must be >= 0, got {self.delay_s!r}")

    def simulate(self, terms: SimTerms) -> None:
        """Add the transport delay of the force commands: ``terms.delay_s``.

        The simulated plant writes the total delay tau (a reading timing offset included) as
        K T + frac and holds u[n-K-1] on [0, frac) and u[n-K] on [frac, T) of each sample
        interval T (avis.drivers.sim.step_map), so a fraction of a sample is exact.

        Parameters
        ----------
        terms : SimTerms
            What the switched-on effects ask of the time-domain simulator (updated in place):
            ``delay_s`` [s] grows by this effect's ``delay_s``.
        """
        # The simulator splits the sample interval at the delay (avis.drivers.sim.step_map).
        terms.delay_s += self.delay_s

    @classmethod
    def fit_frf(cls, values: Mapping[str, float], channel: int | None, terms: FrfTerms) -> None:
        # All columns times exp(-j w tau) (in the sampled model: the hold split exactly).
        terms.delay_s = values["delay_s"]
