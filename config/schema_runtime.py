"""Schema of the ``runtime``, ``supervisor`` and ``simulation`` sections of a payload file.

Owned by the runtime (avis.runtime) and the simulated plant driver; every key optional.
"""
from __future__ import annotations

from .schema import Field, Section

RUNTIME = Section(
    {
        "rate_hz": Field("float", "loop rate [Hz]", required=False, default=2000.0, gt=0, le=50000),
    },
    required=False,
)

SUPERVISOR = Section(
    {
        "ramp_time_s": Field("float", "time to ramp forces to zero on a fault [s]", required=False, default=0.02, gt=0),
    },
    required=False,
)

SIMULATION = Section({}, required=False)
