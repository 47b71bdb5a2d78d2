"""``com_offset``: the true centre of mass is not where the configuration says."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping

from avis.plant.effects.registry import EffectBase, ParamSpec, SchemaField, register
from avis.plant.effects.terms import FrfTerms, SimTerms
from avis.plant.effects.validate import finite


@register
@dataclass(frozen=True)
class ComOffset(EffectBase):
    """The true centre of mass sits at (x_m, y_m) from the plate centroid (seed frame), whatever
    the configuration says: heave and tilts couple through the mass matrix."""

    x_m: float
    y_m: float
    name: ClassVar[str] = "com_offset"
    rank: ClassVar[int] = 10
    main: ClassVar[str] = "x_m"
    null: ClassVar[dict[str, float]] = {"x_m": 0.0, "y_m": 0.0}
    signature: ClassVar[str] = "heave and the tilts couple through the mass matrix (mass-line pattern)"
    standard: ClassVar[dict[str, float]] = {"x_m": 0.004, "y_m": -0.003}
    schema: ClassVar[dict[str, SchemaField]] = {"x_m": SchemaField("float", "true CoM x [m]"),
                                                "y_m": SchemaField("float", "true CoM y [m]")}
    schema_doc: ClassVar[str] = "true centre of mass"
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("x_m", 0.0, -0.15, 0.15, 0.01),
                                            ParamSpec("y_m", 0.0, -0.13, 0.13, 0.01))

    def __post_init__(self) -> None:
        finite(self.x_m, "com_offset.x_m")
        finite(self.y_m, "com_offset.y_m")

    def simulate(self, terms: SimTerms) -> None:
        """Move the true table's centre of mass: ``terms.table["com_x_m"]``, ``["com_y_m"]``.

        avis.drivers.sim.model.true_table puts them into the true TableParameters, whose mass
        matrix is eq. (21) with the CoM term, M = m t t^T + diag(0, Jxx, Jyy), t = [1, y_m, x_m]
        (avis.plant.model.mass_matrix): heave and the tilts couple. With a load-dependent
        spring law every spring moves to its own working point (section 4.2).

        Parameters
        ----------
        terms : SimTerms
            What the switched-on effects ask of the time-domain simulator (updated in place):
            its ``table`` changes get ``com_x_m`` and ``com_y_m`` [m].
        """
        # Eq. (21) with the CoM term of avis.plant.model.mass_matrix: the true table's CoM.
        terms.table["com_x_m"], terms.table["com_y_m"] = self.x_m, self.y_m

    @classmethod
    def fit_frf(cls, values: Mapping[str, float], channel: int | None, terms: FrfTerms) -> None:
        # M = m t t^T + diag(0, Jxx, Jyy), t = [1, y, x]: the mass matrix of the fitted CoM.
        terms.com_x_m, terms.com_y_m = values["x_m"], values["y_m"]
