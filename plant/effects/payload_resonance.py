"""``payload_resonance``: an instrument on its own mount on the plate."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np

from avis.plant.effects.registry import EffectBase, ParamSpec, register, resonance_grid
from avis.plant.effects.terms import FrfTerms, SimTerms
from avis.plant.effects.validate import positive, ratio


@register
@dataclass(frozen=True)
class PayloadResonance(EffectBase):
    """An instrument on its own mount on the plate: a second mass ``mass_kg`` on a spring and
    damper at the plate centroid, resonating at ``frequency_hz`` with ``damping_ratio`` when
    the plate is held. Its mass is part of the payload's configured mass: the rigid plate
    carries ``mass_kg`` less, and above the resonance the instrument decouples."""

    frequency_hz: float
    damping_ratio: float
    mass_kg: float
    name: ClassVar[str] = "payload_resonance"
    rank: ClassVar[int] = 100
    main: ClassVar[str] = "frequency_hz"
    null: ClassVar[dict[str, float]] = {"mass_kg": 0.0}
    signature: ClassVar[str] = "a resonance and anti-resonance pair in heave (the mount's mass decouples above it)"
    standard: ClassVar[dict[str, float]] = {"frequency_hz": 45.0, "damping_ratio": 0.03, "mass_kg": 0.5}
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("mass_kg", 0.0, 0.0, 10.0, 0.05),
                                            ParamSpec("frequency_hz", 30.0, 2.0, 950.0, 0.5),
                                            ParamSpec("damping_ratio", 0.03, 1e-3, 0.5, 0.005))

    @classmethod
    def score_grid(cls, sample_rate_hz: float, force_rms_N: np.ndarray) -> list[tuple[dict[str, float],
                                                                                      dict[str, float]]]:
        # A resonance enters nonlinearly in frequency: score the mass on a frequency grid and
        # start the fit from the best trial.
        step = next(ps.scale for ps in cls.fit if ps.key == "mass_kg")
        return resonance_grid("mass_kg", step, 3.0, 40, (0.02,), sample_rate_hz, True)

    def __post_init__(self) -> None:
        positive(self.frequency_hz, "payload_resonance.frequency_hz")
        ratio(self.damping_ratio, "payload_resonance.damping_ratio")
        positive(self.mass_kg, "payload_resonance.mass_kg")

    def simulate(self, terms: SimTerms) -> None:
        """Ask the augmented model for the mounted mass: ``terms.linear["payload_*"]``.

        avis.plant.augmented then adds its heave coordinate z_p,
        m_p z_p'' = -k_p (z_p - z_c) - c_p (z_p' - z_c'), with k_p = m_p w_p^2,
        c_p = 2 damping_ratio w_p m_p and w_p = 2 pi frequency_hz, and the opposite force on
        the plate at the centroid (in the heave balance (15) only: no moment in (19)).

        Parameters
        ----------
        terms : SimTerms
            What the switched-on effects ask of the time-domain simulator (updated in place):
            its ``linear`` mapping (avis.plant.augmented.LinearEffects keywords) gets
            ``payload_frequency_hz`` [Hz], ``payload_damping_ratio`` [-] and
            ``payload_mass_kg`` [kg].
        """
        terms.linear.update(payload_frequency_hz=self.frequency_hz, payload_damping_ratio=self.damping_ratio,
                            payload_mass_kg=self.mass_kg)

    @classmethod
    def fit_frf(cls, values: Mapping[str, float], channel: int | None, terms: FrfTerms) -> None:
        terms.linear.update(payload_frequency_hz=values["frequency_hz"], payload_damping_ratio=values["damping_ratio"],
                            payload_mass_kg=values["mass_kg"])
