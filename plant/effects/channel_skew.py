"""``channel_skew``: one accelerometer is read later or earlier than the others."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np

from avis.plant.effects.registry import EffectBase, ParamSpec, register
from avis.plant.effects.terms import FrfTerms, SimTerms
from avis.plant.effects.validate import SKEW_LIMIT_SAMPLES, channel as _channel, finite


#: Skews the score test tries [samples] (a multiplexer's are fractions).
SKEW_GRID_SAMPLES = tuple(sorted({sg * t for t in (0.125, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0) for sg in (-1, 1)}))


@register
@dataclass(frozen=True)
class ChannelSkew(EffectBase):
    """Accelerometer ``channel`` is read ``offset_samples`` later (+) or earlier (-) than the
    other channels: a multiplexed converter that reads the sensors one after another, or one
    channel on a converter with a different latency.

    The reading of channel i is that channel's continuous signal shifted by tau_i, so in the
    sampled FRF row i alone is read through the chain with ``offset_samples`` more offset (for a
    band-limited signal, row i times exp(-j w tau_i)). Skew is relative: a shift common to all
    four channels is the measurement chain's ``sampling_offset``, so at most three channels carry
    one. Reported under the contract's name ``sampling_offset`` with ``channel`` set
    (``contract_name``).
    """

    channel: int
    offset_samples: float
    name: ClassVar[str] = "channel_skew"
    rank: ClassVar[int] = 130
    acquisition: ClassVar[bool] = True
    per_channel: ClassVar[bool] = True
    contract_name: ClassVar[str | None] = "sampling_offset"
    main: ClassVar[str] = "offset_samples"
    null: ClassVar[dict[str, float]] = {"offset_samples": 0.0}
    signature: ClassVar[str] = ("one row of the FRF matrix with a phase linear in frequency against the others, "
                                "magnitude unchanged; rigid motion leaks into twist towards Nyquist")
    fit: ClassVar[tuple[ParamSpec, ...]] = (
        ParamSpec("offset_samples", 0.0, -SKEW_LIMIT_SAMPLES, SKEW_LIMIT_SAMPLES, 0.01),)
    # Skew is relative: a shift of all four channels is the chain's common offset, so one
    # channel (the reference) never carries one.
    max_channels: ClassVar[int] = 3

    @classmethod
    def score_grid(cls, sample_rate_hz: float, force_rms_N: np.ndarray) -> list[tuple[dict[str, float],
                                                                                      dict[str, float]]]:
        # A skew of half a sample turns the phase of its row by 1.3 rad at 800 Hz: the
        # derivative at 0 underrates it against effects that are linear in their parameter,
        # so score finite skews (chords) on a grid of both signs.
        return [({"offset_samples": float(tau)},) * 2 for tau in SKEW_GRID_SAMPLES]

    def __post_init__(self) -> None:
        object.__setattr__(self, "channel", _channel(self.channel, "sampling_offset.channel"))
        v = finite(self.offset_samples, "sampling_offset.offset_samples")
        if not -SKEW_LIMIT_SAMPLES <= v <= SKEW_LIMIT_SAMPLES:
            raise ValueError(f"sampling_offset.offset_samples of one channel must be within +-{SKEW_LIMIT_SAMPLES:g} "
                             f"samples of the others, got {v!r}")

    def simulate(self, terms: SimTerms) -> None:
        """Shift one plate reading in time: ``terms.skews``.

        The simulated plant reads that channel at its own fraction of the sample interval with
        the step's exact map (avis.drivers.sim.skew); the floor readings are not skewed.

        Parameters
        ----------
        terms : SimTerms
            What the switched-on effects ask of the time-domain simulator (updated in place):
            ``skews`` gets ``(channel, offset_samples)`` (channel 1..4, [samples]).
        """
        terms.skews.append((self.channel, self.offset_samples))  # avis.drivers.sim.skew reads it late

    @classmethod
    def fit_frf(cls, values: Mapping[str, float], channel: int | None, terms: FrfTerms) -> None:
        # Row i read through the chain with tau_i more offset (avis.tools.diagnosis.effects.frf).
        if channel is not None and values["offset_samples"] != 0.0:
            terms.skews[channel - 1] = terms.skews.get(channel - 1, 0.0) + values["offset_samples"]
