"""Spring working point (seed section 4.2): stiffness as a function of the static load.

The seed's springs are nonlinear (Fig. 6); linearised at the working point their stiffness
follows an empirical logarithmic law in the static force (Fig. 7). A heavier payload therefore
gets stiffer springs, and an off-centre payload unequal ones.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from avis.plant.geometry import point_map, spring_points_m
from avis.plant.parameters import STANDARD_GRAVITY_M_PER_S2, TableParameters


@dataclass(frozen=True)
class SpringLaw:
    """k(F) for one spring.

    ``constant``: k = stiffness_N_per_m whatever the load.
    ``logarithmic``: k = stiffness_N_per_m + slope_N_per_m * ln(F / reference_load_N), the
    seed's empirical working-point law (section 4.2, Fig. 7).
    """

    law: Literal["constant", "logarithmic"] = "constant"
    stiffness_N_per_m: float = 6958.0
    reference_load_N: float = 19.274 * STANDARD_GRAVITY_M_PER_S2 / 4
    slope_N_per_m: float = 0.0

    def __post_init__(self) -> None:
        if self.law not in ("constant", "logarithmic"):
            raise ValueError(f"unknown spring law {self.law!r}")
        if not self.stiffness_N_per_m > 0 or not self.reference_load_N > 0:
            raise ValueError("spring law needs positive stiffness and reference load")

    def stiffness(self, load_N: np.ndarray | float) -> np.ndarray:
        """Working-point stiffness [N/m] at static load(s) [N].

        Parameters
        ----------
        load_N : float or array [N]
            Static force carried by the spring(s); positive for the logarithmic law.

        Returns
        -------
        array [N/m]
            Stiffness k(F) of section 4.2, same shape as load_N.
        """
        load = np.asarray(load_N, dtype=float)
        if self.law == "constant":
            return np.full_like(load, self.stiffness_N_per_m)
        if np.any(load <= 0):
            raise ValueError("logarithmic spring law needs a positive static load on every spring")
        k = self.stiffness_N_per_m + self.slope_N_per_m * np.log(load / self.reference_load_N)
        if np.any(k <= 0):
            raise ValueError(f"spring law gives non-positive stiffness {k} at loads {load} N")
        return k


@dataclass(frozen=True)
class StaticState:
    """Static equilibrium under gravity.

    Attributes
    ----------
    load_N : ndarray, shape (4,)
        Static force carried by each spring [N].
    deflection_m : ndarray, shape (4,)
        Static deflection of each spring, linearised at its working point (load / k) [m].
    stiffness_N_per_m : ndarray, shape (4,)
        Working-point stiffness of each spring [N/m].
    """

    load_N: np.ndarray
    deflection_m: np.ndarray
    stiffness_N_per_m: np.ndarray


def static_state(p: TableParameters, law: SpringLaw | None = None, iterations: int = 50) -> StaticState:
    """Static loads and deflections of the springs, and their working-point stiffness.

    The weight m g acts at the centre of mass; four springs carry it, which is statically
    indeterminate, so the loads follow from the spring stiffnesses (K_s q = W, f = k T_s q).
    With a load-dependent law the stiffness and the load distribution are iterated to a fixed
    point. The actuator suspensions are assumed to be re-centred and carry no static load (the
    seed neglects the static weight in the dynamics, section 3.2).

    Parameters
    ----------
    p : TableParameters
        Mass, centre-of-mass offset, geometry and (when no law is given) spring stiffnesses.
    law : SpringLaw or None
        Load-dependent stiffness of every spring (section 4.2); None keeps the stiffnesses
        of p.
    iterations : int
        Most fixed-point iterations of stiffness and load distribution with a law [-].

    Returns
    -------
    StaticState
        Loads [N], deflections [m] and working-point stiffnesses [N/m] of the four springs.
    """
    Ts = point_map(spring_points_m(p.L1_m, p.L2_m))
    W = p.mass_kg * STANDARD_GRAVITY_M_PER_S2 * np.array([1.0, p.com_y_m, p.com_x_m])
    k = p.springs_N_per_m if law is None else law.stiffness(np.full(4, W[0] / 4))
    for _ in range(iterations):
        q = np.linalg.solve(Ts.T @ np.diag(k) @ Ts, W)
        load = k * (Ts @ q)
        if law is None:
            break
        k_new = law.stiffness(load)
        if np.allclose(k_new, k, rtol=1e-12, atol=0):
            k = k_new
            break
        k = k_new
    q = np.linalg.solve(Ts.T @ np.diag(k) @ Ts, W)
    load = k * (Ts @ q)
    return StaticState(load_N=load, deflection_m=load / k, stiffness_N_per_m=np.asarray(k, dtype=float))
