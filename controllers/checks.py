"""Acceptance checks of a designed controller on its sampled-loop analysis.

Every design is checked for a stable sampled loop (:func:`stability_check`); a design module
(avis.controllers.designs) adds its own performance checks and, as every built-in design does,
:func:`margin_checks`: nothing runs on a table without GM >= 6 dB and PM >= 35 deg on every SISO
loop (broken at one actuator, the others closed).
"""
from __future__ import annotations

from dataclasses import dataclass

from avis.controllers.sampled import LoopAnalysis

MIN_GAIN_MARGIN_DB = 6.0
MIN_PHASE_MARGIN_DEG = 35.0


@dataclass(frozen=True)
class Check:
    """One acceptance check: what, the measured value, the limit, passed or not."""

    name: str
    value: float
    limit: str
    passed: bool

    def summary(self) -> dict:
        """The check as a JSON-able mapping (name, value, limit, passed)."""
        return {"name": self.name, "value": self.value, "limit": self.limit, "passed": self.passed}


def stability_check(a: LoopAnalysis) -> Check:
    """The check every design must pass: spectral radius of the sampled loop below 1.

    Parameters
    ----------
    a : LoopAnalysis
        The design's sampled-loop analysis.

    Returns
    -------
    Check
    """
    return Check("spectral radius of the sampled loop", a.spectral_radius, "< 1", a.stable)


def margin_checks(a: LoopAnalysis) -> list[Check]:
    """Gain margin [dB] and phase margin [deg] of every loop broken at one actuator.

    Parameters
    ----------
    a : LoopAnalysis
        The design's sampled-loop analysis.

    Returns
    -------
    list of Check
        Two per loop: GM >= :data:`MIN_GAIN_MARGIN_DB`, PM >= :data:`MIN_PHASE_MARGIN_DEG`.
    """
    out = []
    for i, m in enumerate(a.loop_at_a_time):
        out.append(Check(f"loop {i + 1} gain margin [dB]", m.gain_margin_db, f">= {MIN_GAIN_MARGIN_DB}",
                         m.gain_margin_db >= MIN_GAIN_MARGIN_DB))
        out.append(Check(f"loop {i + 1} phase margin [deg]", m.phase_margin_deg, f">= {MIN_PHASE_MARGIN_DEG}",
                         m.phase_margin_deg >= MIN_PHASE_MARGIN_DEG))
    return out
