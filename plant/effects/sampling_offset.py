"""``sampling_offset``: the readings are taken later or earlier than the model assumes."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping

from avis.plant.effects.registry import EffectBase, ParamSpec, register
from avis.plant.effects.terms import FrfTerms, SimTerms
from avis.plant.effects.validate import finite


@register
@dataclass(frozen=True)
class SamplingOffset(EffectBase):
    """The readings are taken ``offset_samples`` later (+) or earlier (-) than the model assumes
    (ADC convention, converter latency, channel skew); part of the measurement chain."""

    offset_samples: float
    name: ClassVar[str] = "sampling_offset"
    rank: ClassVar[int] = 120
    acquisition: ClassVar[bool] = True
    measurement: ClassVar[bool] = True
    main: ClassVar[str] = "offset_samples"
    null: ClassVar[dict[str, float]] = {"offset_samples": 0.0}
    signature: ClassVar[str] = "phase linear in frequency on every FRF, either sign, magnitude unchanged"
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("offset_samples", 0.0, -0.999, 64.0, 0.01),)

    def __post_init__(self) -> None:
        v = finite(self.offset_samples, "sampling_offset.offset_samples")
        if not -1.0 < v <= 64.0:
            raise ValueError(f"sampling_offset.offset_samples must be in (-1, 64], got {v!r}")

    def simulate(self, terms: SimTerms) -> None:
        """Add the timing offset of every reading: ``terms.offset_samples``.

        By time invariance the simulated plant realises it as that much more delay of the force
        commands (a negative offset: the readings one row earlier and offset + 1 samples of delay).

        Parameters
        ----------
        terms : SimTerms
            What the switched-on effects ask of the time-domain simulator (updated in place):
            ``offset_samples`` [samples] grows by this effect's ``offset_samples``.
        """
        terms.offset_samples += self.offset_samples

    @classmethod
    def fit_frf(cls, values: Mapping[str, float], channel: int | None, terms: FrfTerms) -> None:
        terms.chain = terms.chain.with_(offset_samples=terms.chain.offset_samples + values["offset_samples"])
