"""``sensor_highpass``: AC coupling of every plate accelerometer."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping

from avis.plant.effects.registry import EffectBase, ParamSpec, SchemaField, register
from avis.plant.effects.terms import FrfTerms, SimTerms
from avis.plant.effects.validate import positive


@register
@dataclass(frozen=True)
class SensorHighpass(EffectBase):
    """AC coupling of every plate accelerometer: first-order high-pass s / (s + 2 pi corner_hz)
    acting on the continuous signal before sampling."""

    corner_hz: float
    name: ClassVar[str] = "sensor_highpass"
    rank: ClassVar[int] = 70
    main: ClassVar[str] = "corner_hz"
    null: ClassVar[dict[str, float]] = {"corner_hz": 0.0}
    signature: ClassVar[str] = "magnitude drop and phase lead at the low end only"
    standard: ClassVar[dict[str, float]] = {"corner_hz": 0.8}
    schema: ClassVar[dict[str, SchemaField]] = {"corner_hz": SchemaField("float", "AC coupling corner [Hz]", gt=0)}
    schema_doc: ClassVar[str] = "sensor low-frequency roll-off"
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("corner_hz", 0.0, 0.0, 30.0, 0.1),)

    def __post_init__(self) -> None:
        positive(self.corner_hz, "sensor_highpass.corner_hz")

    def simulate(self, terms: SimTerms) -> None:
        """Ask the augmented model for the AC coupling: ``terms.linear["highpass_corner_hz"]``.

        avis.plant.augmented then adds, per plate sensor, a state h' = y - w_c h and its
        integral (w_c = 2 pi corner_hz, y its true acceleration Y_i = s^2 Z_i^* of eq. (39)): the
        signal read is y - w_c h = s / (s + w_c) y, and the integrating ADC averages it through
        the integral. The floor sensors stay DC-coupled.

        Parameters
        ----------
        terms : SimTerms
            What the switched-on effects ask of the time-domain simulator (updated in place):
            its ``linear`` mapping (avis.plant.augmented.LinearEffects keywords) gets
            ``highpass_corner_hz`` [Hz].
        """
        terms.linear["highpass_corner_hz"] = self.corner_hz  # 4 AC-coupling states and their integrals

    @classmethod
    def fit_frf(cls, values: Mapping[str, float], channel: int | None, terms: FrfTerms) -> None:
        # All rows times (j f / f_c) / (1 + j f / f_c).
        hp = values["corner_hz"]
        terms.linear["highpass_corner_hz"] = hp if hp > 0 else None
