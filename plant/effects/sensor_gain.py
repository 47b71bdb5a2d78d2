"""``sensor_gain``: one sensor channel's gain differs from the configured one.

Simulated on the output row of the augmented model (the sensor gains); in the FRF, row i times g.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from avis.plant.effects.registry import ChannelGain, SchemaField, gain_schema, register


@register
@dataclass(frozen=True)
class SensorGain(ChannelGain):
    """Accelerometer ``channel`` reads ``gain`` times the true acceleration."""

    name: ClassVar[str] = "sensor_gain"
    rank: ClassVar[int] = 30
    signature: ClassVar[str] = "one row of the FRF matrix scaled at all frequencies; rigid motion leaks into twist"
    standard: ClassVar[dict[str, Any]] = {"channel": 3, "gain": 0.995}
    schema: ClassVar[dict[str, SchemaField]] = gain_schema("sensor", "reading / true")
    schema_doc: ClassVar[str] = "sensor gain errors: channel + gain, or gains for all four"
    sim_gains: ClassVar[str] = "sensor_gains"
    frf_factors: ClassVar[str] = "row"
