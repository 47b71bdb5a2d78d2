"""``loop_shaping+fxlms``: loop shaping plus the adaptive floor feedforward (avis.controllers.fxlms).

The cancelling gains are learnt online from zero (filtered-x LMS) through the secondary path of
the loop-shaping loop, with the model feedforward's prefilter; so it composes with loop shaping
only and needs the model feedforward built first.
"""
from __future__ import annotations

from typing import Any

from avis.runtime.feedforward_stage import MODEL
from avis.runtime.modes import StageKind, register_stage

FEEDBACK = "loop_shaping"


def build(cfg: Any, rate_hz: float, controllers: dict[str, Any], built: dict[str, Any]) -> Any:
    """The adaptive feedforward beside the payload's loop shaping (None without a loop shaping)."""
    from avis.controllers.feedforward import feedforward_spec
    from avis.controllers.fxlms import FxlmsFeedforward, FxlmsSpec

    if FEEDBACK not in controllers:
        return None
    return FxlmsFeedforward(cfg.table, rate_hz, controllers[FEEDBACK], FxlmsSpec(prefilter=feedforward_spec(cfg)))


STAGE = register_stage(StageKind(suffix="fxlms", kind="fxlms", what="adaptive feedforward", build=build,
                                 feedback=(FEEDBACK,), needs=(MODEL,), adaptive=True, order=20))
