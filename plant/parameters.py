"""Physical parameters of the isolation table (seed sections 3-4), as frozen dataclasses.

Units are part of every field name. Nothing here knows about files: the YAML loader in
``avis.config`` builds these objects, the model in :mod:`avis.plant.model` consumes them.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import numpy as np

STANDARD_GRAVITY_M_PER_S2 = 9.80665


def _four(values: float | Sequence[float], name: str) -> tuple[float, float, float, float]:
    """Normalise a scalar or a 4-sequence to a 4-tuple of floats."""
    arr = np.broadcast_to(np.asarray(values, dtype=float), (4,)) if np.ndim(values) == 0 else np.asarray(values, dtype=float)
    if arr.shape != (4,):
        raise ValueError(f"{name}: expected one value or four (one per spring), got shape {arr.shape}")
    return tuple(float(v) for v in arr)  # type: ignore[return-value]


@dataclass(frozen=True)
class TableParameters:
    """Parameters of the 3-DOF table model (seed eqs. 5-26).

    Parameters
    ----------
    L1_m, L2_m : float
        Spring spacing along x and y [m] (seed: 0.348, 0.300).
    a_m : float
        Distance of each actuator from its spring along x [m] (seed: 0.055), eqs. 9-12.
    mass_kg : float
        Suspended mass m [kg] (plate, sensor-actuator units, half the springs, payload).
    inertia_xx_kgm2, inertia_yy_kgm2 : float
        Moments of inertia about axes through the centre of mass [kg m^2].
    spring_stiffness_N_per_m : float or 4 floats
        Stiffness k of each spring at its working point [N/m]; one value for all or one per
        spring (the working-point law gives off-centre payloads unequal springs).
    actuator_stiffness_N_per_m : float
        Actuator suspension stiffness ka [N/m] (eq. 14).
    actuator_damping_Ns_per_m : float
        Actuator damping Da [N s/m] (eq. 14).
    com_x_m, com_y_m : float
        Centre of mass offset from the plate centroid [m], seed frame (x along L1, y along L2).
        The seed assumes zero (section 3.1); a non-zero offset couples heave and tilt through
        the mass matrix.
    """

    L1_m: float = 0.348
    L2_m: float = 0.300
    a_m: float = 0.055
    mass_kg: float = 19.274
    inertia_xx_kgm2: float = 0.313
    inertia_yy_kgm2: float = 0.228
    spring_stiffness_N_per_m: tuple[float, float, float, float] | float = 6958.0
    actuator_stiffness_N_per_m: float = 8902.0
    actuator_damping_Ns_per_m: float = 20.0
    com_x_m: float = 0.0
    com_y_m: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "spring_stiffness_N_per_m", _four(self.spring_stiffness_N_per_m, "spring_stiffness_N_per_m")
        )
        checks = {
            "L1_m": self.L1_m > 0,
            "L2_m": self.L2_m > 0,
            "a_m": 0 < self.a_m < self.L1_m / 2,
            "mass_kg": self.mass_kg > 0,
            "inertia_xx_kgm2": self.inertia_xx_kgm2 > 0,
            "inertia_yy_kgm2": self.inertia_yy_kgm2 > 0,
            "spring_stiffness_N_per_m": min(self.spring_stiffness_N_per_m) > 0,  # type: ignore[arg-type]
            "actuator_stiffness_N_per_m": self.actuator_stiffness_N_per_m >= 0,
            "actuator_damping_Ns_per_m": self.actuator_damping_Ns_per_m >= 0,
            "com_x_m": abs(self.com_x_m) < self.L1_m / 2,
            "com_y_m": abs(self.com_y_m) < self.L2_m / 2,
        }
        for key, ok in checks.items():
            if not (ok and np.all(np.isfinite(np.asarray(getattr(self, key), dtype=float)))):
                raise ValueError(f"non-physical table parameter {key}={getattr(self, key)!r}")

    @property
    def springs_N_per_m(self) -> np.ndarray:
        """Per-spring stiffness as an array of shape (4,) [N/m]."""
        return np.asarray(self.spring_stiffness_N_per_m, dtype=float)

    @property
    def mean_spring_stiffness_N_per_m(self) -> float:
        """Mean spring stiffness [N/m], the scalar k of the seed."""
        return float(np.mean(self.springs_N_per_m))

    def with_(self, **changes: Any) -> "TableParameters":
        """Return a copy with some fields changed (validated again).

        Parameters
        ----------
        **changes : Any
            New values by field name, in the fields' units (``mass_kg=25.0``).

        Returns
        -------
        TableParameters
            The copy; a non-physical value raises ValueError as in the constructor.
        """
        return replace(self, **changes)


#: The seed's table after model updating (section 5), the default payload.
SEED_UPDATED = TableParameters()

#: The seed's parameters before model updating (sections 4.3-4.4): k = 7282 N/m,
#: ka = 10.2 N/mm, Da = 20.7 Ns/m.
SEED_PRE_UPDATE = TableParameters(
    spring_stiffness_N_per_m=7282.0, actuator_stiffness_N_per_m=10200.0, actuator_damping_Ns_per_m=20.7
)
