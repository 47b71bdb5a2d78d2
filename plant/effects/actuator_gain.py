"""``actuator_gain``: one actuator channel's gain differs from the configured one.

Simulated on the input column of the augmented model (the actuator gains); in the FRF, column j times g.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from avis.plant.effects.registry import ChannelGain, SchemaField, gain_schema, register


@register
@dataclass(frozen=True)
class ActuatorGain(ChannelGain):
    """Actuator ``channel`` delivers ``gain`` times the commanded force."""

    name: ClassVar[str] = "actuator_gain"
    rank: ClassVar[int] = 40
    signature: ClassVar[str] = "one column of the FRF matrix scaled at all frequencies"
    standard: ClassVar[dict[str, Any]] = {"channel": 2, "gain": 1.01}
    schema: ClassVar[dict[str, SchemaField]] = gain_schema("actuator", "delivered / commanded")
    schema_doc: ClassVar[str] = "actuator gain errors: channel + gain, or gains for all four"
    sim_gains: ClassVar[str] = "actuator_gains"
    frf_factors: ClassVar[str] = "col"
