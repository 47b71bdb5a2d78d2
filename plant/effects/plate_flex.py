"""``plate_flex``: the plate's first twist mode (what the rigid-plate constraint (4) forbids)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np

from avis.plant.effects.registry import EffectBase, ParamSpec, SchemaField, inverse_report, register, resonance_grid
from avis.plant.effects.terms import FrfTerms, SimTerms
from avis.plant.effects.validate import positive, ratio


@register
@dataclass(frozen=True)
class PlateFlex(EffectBase):
    """First twist mode of the plate (the motion constraint (4) forbids for a rigid plate).

    Shape w(x, y) = 4 x y / (L1 L2), +-1 at the spring corners, so at the collocated sensors it
    is the twist pattern (+,-,+,-) scaled by (1 - 2 a / L1). ``frequency_hz`` and
    ``damping_ratio`` are those of the twist mode of the supported plate (springs and actuators
    included), ``modal_mass_kg`` its modal mass for that normalisation (default m / 9, a
    uniform plate over the spring rectangle).
    """

    frequency_hz: float
    damping_ratio: float
    modal_mass_kg: float | None = None
    name: ClassVar[str] = "plate_flex"
    rank: ClassVar[int] = 20
    main: ClassVar[str] = "frequency_hz"
    null: ClassVar[dict[str, float]] = {"modal_mass_kg": math.inf}
    signature: ClassVar[str] = "a resonance seen only in the twist combination y1 - y2 + y3 - y4"
    standard: ClassVar[dict[str, float]] = {"frequency_hz": 330.0, "damping_ratio": 0.02, "modal_mass_kg": 200.0}
    schema: ClassVar[dict[str, SchemaField]] = {
        "frequency_hz": SchemaField("float", "twist mode frequency [Hz]", gt=0),
        "damping_ratio": SchemaField("float", "twist mode damping ratio", ge=0, lt=1),
        "modal_mass_kg": SchemaField("float", "modal mass (default m / 9) [kg]", required=False, default=None,
                                     gt=0, nullable=True)}
    schema_doc: ClassVar[str] = "first twist mode of the plate"
    # Internal amplitude: the inverse modal mass, so that "no flex" (0) is a finite null.
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("inv_modal_mass_per_kg", 0.0, 0.0, 50.0, 0.05),
                                            ParamSpec("frequency_hz", 300.0, 15.0, 990.0, 5.0),
                                            ParamSpec("damping_ratio", 0.02, 1e-3, 0.3, 0.005))

    def __post_init__(self) -> None:
        positive(self.frequency_hz, "plate_flex.frequency_hz")
        ratio(self.damping_ratio, "plate_flex.damping_ratio")
        if self.modal_mass_kg is not None:
            positive(self.modal_mass_kg, "plate_flex.modal_mass_kg")

    def simulate(self, terms: SimTerms) -> None:
        """Ask the augmented model for the twist mode: ``terms.linear["flex_*"]``.

        avis.plant.augmented then adds the twist coordinate as a fourth generalised coordinate
        (eqs. (13)-(19) with one more column, the class's shape w at the spring and actuator
        points: constraint (4) released) with modal stiffness (2 pi frequency_hz)^2 m_f and damping
        2 damping_ratio (2 pi frequency_hz) m_f at least; building the model raises ValueError
        when ``frequency_hz`` is below the twist frequency the springs alone give.

        Parameters
        ----------
        terms : SimTerms
            What the switched-on effects ask of the time-domain simulator (updated in place):
            its ``linear`` mapping (avis.plant.augmented.LinearEffects keywords) gets
            ``flex_frequency_hz`` [Hz], ``flex_damping_ratio`` [-] and ``flex_modal_mass_kg``
            [kg] (None: m / 9).
        """
        terms.linear.update(flex_frequency_hz=self.frequency_hz, flex_damping_ratio=self.damping_ratio,
                            flex_modal_mass_kg=self.modal_mass_kg)

    @classmethod
    def fit_frf(cls, values: Mapping[str, float], channel: int | None, terms: FrfTerms) -> None:
        # + (-w^2) w w^T / (m_f (w_f^2 - w^2 + 2 j z w_f w)): the inverse modal mass is the one of
        # the unit twist vector at the sensors; the augmented model's twist coordinate is +-1 at
        # the spring corners.
        terms.linear.update(flex_frequency_hz=values["frequency_hz"], flex_damping_ratio=values["damping_ratio"],
                            flex_inv_modal_mass_per_kg=values["inv_modal_mass_per_kg"] / terms.wa_norm2)

    @classmethod
    def score_grid(cls, sample_rate_hz: float, force_rms_N: np.ndarray) -> list[tuple[dict[str, float],
                                                                                      dict[str, float]]]:
        # A resonance enters nonlinearly in frequency: score the amplitude on a frequency grid,
        # start the fit from the best frequency with no amplitude.
        step = next(ps.scale for ps in cls.fit if ps.key == "inv_modal_mass_per_kg")
        return resonance_grid("inv_modal_mass_per_kg", step, 20.0, 40, (0.005, 0.03), sample_rate_hz, False)

    @classmethod
    def kernel_band(cls, values: Mapping[str, float], df_hz: float) -> tuple[float, float]:
        fr, z = values["frequency_hz"], values["damping_ratio"]
        return fr, max(4.0 * df_hz, 12.0 * z * fr)

    @classmethod
    def report(cls, values: Mapping[str, float], std: Mapping[str, float]) -> dict[str, dict[str, float]]:
        return {"frequency_hz": {"value": values["frequency_hz"], "std": std.get("frequency_hz", float("nan"))},
                "damping_ratio": {"value": values["damping_ratio"], "std": std.get("damping_ratio", float("nan"))},
                "modal_mass_kg": inverse_report(values["inv_modal_mass_per_kg"],
                                                std.get("inv_modal_mass_per_kg", float("nan")))}
