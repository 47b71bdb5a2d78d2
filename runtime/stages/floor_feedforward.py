"""``X+ff``: the model-based floor feedforward (avis.controllers.feedforward) beside feedback X.

The actuators also cancel the spring and damper forces the measured floor motion b1..b4
injects. It composes with every design; it needs a driver with floor sensors.
"""
from __future__ import annotations

from typing import Any

from avis.runtime.feedforward_stage import MODEL
from avis.runtime.modes import StageKind, register_stage


def build(cfg: Any, rate_hz: float, controllers: dict[str, Any], built: dict[str, Any]) -> Any:
    """The payload's model feedforward filter at ``rate_hz`` [Hz] (DesignError when it cannot be)."""
    from avis.controllers.feedforward import design_feedforward, feedforward_spec

    return design_feedforward(cfg.table, rate_hz, feedforward_spec(cfg))


STAGE = register_stage(StageKind(suffix="ff", kind=MODEL, what="floor feedforward", build=build, order=10))
