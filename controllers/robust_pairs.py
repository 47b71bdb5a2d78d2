"""Robust stability over every PAIR of perturbations of an uncertainty set (two varied at once).

:class:`avis.controllers.objectives.UncertaintySet` varies one thing at a time (mass, spring
stiffness, actuator stiffness, an extra transport delay, a first-order actuator lag, one sensor's
gain). A table meets two of them at once (a light payload on a slow amplifier), so this module
builds the plant of every pair of its members that vary different things (mass x0.3 with mass x3
is no plant) and gives the sampled loop's spectral radius with each.
"""
from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import control
import numpy as np

from avis.plant import TableParameters, state_space

from avis.controllers.objectives import UncertaintySet, delayed_zoh_plant
from avis.controllers.sampled import DiscretePlant, closed_loop_matrix, discrete_plant


@dataclass(frozen=True)
class Perturbation:
    """One member of the set: what it varies (``kind``) and by how much.

    Attributes
    ----------
    name : str
        As :meth:`UncertaintySet.members` names it (``mass x0.3``).
    kind : str
        ``mass``, ``k``, ``ka``, ``delay``, ``lag`` or ``sensor i``: two of one kind never pair.
    factor : float
        Mass / stiffness factor or sensor gain [-]; delay [s]; lag corner [Hz].
    """

    name: str
    kind: str
    factor: float


def perturbations(u: UncertaintySet) -> list[Perturbation]:
    """The members of ``u`` as :class:`Perturbation` (the order of :meth:`UncertaintySet.members`)."""
    out = [Perturbation(f"mass x{f:g}", "mass", f) for f in u.mass_factors]
    for f in u.stiffness_factors:
        out += [Perturbation(f"k x{f:g}", "k", f), Perturbation(f"ka x{f:g}", "ka", f)]
    if u.extra_delay_s > 0:
        out.append(Perturbation(f"+{u.extra_delay_s * 1e3:g} ms delay", "delay", u.extra_delay_s))
    if u.actuator_lag_hz > 0:
        out.append(Perturbation(f"{u.actuator_lag_hz:g} Hz actuator lag", "lag", u.actuator_lag_hz))
    if u.sensor_gain != 1.0:
        out += [Perturbation(f"sensor {i + 1} gain {u.sensor_gain:g}", f"sensor {i + 1}", u.sensor_gain)
                for i in range(4)]
    return out


@functools.lru_cache(maxsize=512)
def perturbed_plant(p: TableParameters, rate_hz: float, parts: tuple[Perturbation, ...]) -> DiscretePlant:
    """The sampled plant with every perturbation of ``parts`` applied at once (cached: the pairs of
    one payload are the same for every design and sensor mask).

    Parameters
    ----------
    p : TableParameters
        The nominal table.
    rate_hz : float
        Loop rate [Hz].
    parts : tuple of Perturbation
        Of different kinds.

    Returns
    -------
    DiscretePlant
    """
    q, delay, lag_hz, gains = p, 0.0, 0.0, np.ones(4)
    for x in parts:
        if x.kind == "mass":
            q = q.with_(mass_kg=q.mass_kg * x.factor, inertia_xx_kgm2=q.inertia_xx_kgm2 * x.factor,
                        inertia_yy_kgm2=q.inertia_yy_kgm2 * x.factor)
        elif x.kind == "k":
            q = q.with_(spring_stiffness_N_per_m=tuple(q.springs_N_per_m * x.factor))
        elif x.kind == "ka":
            q = q.with_(actuator_stiffness_N_per_m=q.actuator_stiffness_N_per_m * x.factor)
        elif x.kind == "delay":
            delay = x.factor
        elif x.kind == "lag":
            lag_hz = x.factor
        else:
            gains[int(x.kind.split()[1]) - 1] = x.factor
    if delay == 0.0 and lag_hz == 0.0:
        d = discrete_plant(q, rate_hz)
    else:
        sys = state_space(q).to_control("actuator_accel", ("u",))
        if lag_hz > 0:
            wa = 2 * np.pi * lag_hz
            sys = sys * control.ss(-wa * np.eye(4), wa * np.eye(4), np.eye(4), np.zeros((4, 4)))
        d = delayed_zoh_plant(sys, rate_hz, delay)
    return DiscretePlant(d.Ad, d.Bd, gains[:, None] * d.C, gains[:, None] * d.D, rate_hz)


def pair_spectral_radii(p: TableParameters, rate_hz: float, A: np.ndarray, B: np.ndarray, C: np.ndarray,
                        D: np.ndarray, u: UncertaintySet | None = None) -> dict[str, float]:
    """Spectral radius of the sampled loop on every pair of perturbations of different kinds.

    Parameters
    ----------
    p : TableParameters
        The nominal table.
    rate_hz : float
        Loop rate [Hz].
    A, B, C, D : ndarray
        The discrete controller (accelerations [m/s^2] in, forces [N] out).
    u : UncertaintySet, optional
        Default :class:`UncertaintySet` (63 pairs of its 12 members).

    Returns
    -------
    dict
        ``"mass x0.3 + +1.5 ms delay"`` -> spectral radius (< 1: stable).
    """
    parts = perturbations(u or UncertaintySet())
    out = {}
    for a, b in itertools.combinations(parts, 2):
        if a.kind == b.kind:
            continue
        plant = perturbed_plant(p, rate_hz, (a, b))
        out[f"{a.name} + {b.name}"] = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(plant, A, B, C, D)))))
    return out
