"""Schema of the ``controllers`` section of a payload file.

Owned by the controllers (avis.controllers); every key is optional with a default so a payload
file need only state what differs.
"""
from __future__ import annotations

from .schema import Field, Section

CONTROLLERS = Section(
    {
        "loop_shaping": Section(
            {
                "bandwidth_hz": Field("float", "crossover of the skyhook loop [Hz]", required=False, default=50.0, gt=0),
            },
            required=False,
        ),
        "observer": Section(
            {
                "observer_speed_factor": Field("float", "observer poles relative to plant poles", required=False,
                                               default=3.0, gt=0),
            },
            required=False,
        ),
    },
    doc="controller design specifications",
    required=False,
)
