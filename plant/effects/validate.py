"""Shared validators of the effect parameters: errors that name the effect and the key."""
from __future__ import annotations

import math

#: Largest skew of one channel against the others [samples] (a multiplexer's is below one).
SKEW_LIMIT_SAMPLES = 8.0


def finite(value: float, what: str) -> float:
    """``value`` as a float; ValueError naming ``what`` unless it is finite."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {value!r}")
    return value


def positive(value: float, what: str) -> float:
    """``value`` as a float; ValueError naming ``what`` unless it is finite and > 0."""
    value = finite(value, what)
    if value <= 0:
        raise ValueError(f"{what} must be > 0, got {value!r}")
    return value


def channel(value: int, what: str) -> int:
    """``value`` as a channel number 1..4; ValueError naming ``what`` otherwise."""
    if isinstance(value, bool) or int(value) != value or not 1 <= int(value) <= 4:
        raise ValueError(f"{what} must be a channel number 1..4, got {value!r}")
    return int(value)


def ratio(value: float, what: str) -> float:
    """A damping ratio in [0, 1)."""
    if not 0 <= finite(value, what) < 1:
        raise ValueError(f"{what} must be in [0, 1), got {value!r}")
    return float(value)
