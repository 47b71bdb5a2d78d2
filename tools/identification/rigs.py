"""The seed's test rigs (sections 4.2-4.3) as small FRF models the generic updater fits.

* **Single-mount rig**: one mass m on one spring k with one actuator (stiffness ka, damping
  Da, eq. 14) in parallel, m x'' + Da (x' - d') + (k + ka)(x - d) = u. Inputs: the actuator
  force u [N] or the base motion d (given as acceleration); outputs: the mass's acceleration or
  displacement. k and ka act in parallel, so a single mount sees only their sum.
* **Actuator rig** (Fig. 8-10, eqs. 27-31): force F_a over coil voltage U_a of the moving-coil
  actuator,

      F_a / U_a = -m_a C2 s^2 / (m_a L s^3 + (R m_a + d_a L) s^2 + (d_a R + C1 C2 + k_a L) s + k_a R).

  Dividing through by m_a shows what the data can determine: C2 / R (or C2 / L), k_a / m_a,
  d_a / m_a, C1 C2 / (m_a R) and the coil pole R / L. The seed therefore weighed m_a
  (342.75 g) and measured R (6.34 Ohm) and fitted k_a, d_a and C2 with C1 = 0 and L = 0; the
  inductance is added here when the data show the coil pole (:func:`fit_actuator`).

Both use :func:`avis.tools.identification.updating.fit_frf_model` (least squares with the Jacobian, standard
deviations and correlations from it), so their results read like the table's.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Sequence, cast

import numpy as np
import scipy.stats

from avis.tools.identification.updating import FitResult, fit_frf_model

RIG_INPUTS = ("force", "base_accel")
RIG_OUTPUTS = ("accel", "disp")


@dataclass(frozen=True)
class SingleMountRig:
    """One mass on one mount (seed section 4.2 and eq. 14 for a single corner).

    Attributes
    ----------
    mass_kg : float
        Suspended mass [kg].
    spring_stiffness_N_per_m : float
        Passive spring k [N/m].
    actuator_stiffness_N_per_m : float
        Actuator suspension ka [N/m] (0 without an actuator).
    actuator_damping_Ns_per_m : float
        Actuator damping Da [N s/m].
    input_gain_N_per_unit : float
        Force per unit of the recorded input (1 when the input is recorded in newtons; the
        force constant of a voltage-driven rig, or 1 in normalised units).
    """

    mass_kg: float = 19.274 / 4
    spring_stiffness_N_per_m: float = 6958.0
    actuator_stiffness_N_per_m: float = 8902.0
    actuator_damping_Ns_per_m: float = 20.0
    input_gain_N_per_unit: float = 1.0

    def __post_init__(self) -> None:
        for key, value in asdict(self).items():
            if not np.isfinite(value) or value < 0 or (key == "mass_kg" and value == 0):
                raise ValueError(f"non-physical single-mount parameter {key}={value!r}")

    @property
    def natural_frequency_hz(self) -> float:
        return float(np.sqrt((self.spring_stiffness_N_per_m + self.actuator_stiffness_N_per_m) / self.mass_kg) / (2 * np.pi))


SINGLE_MOUNT_NAMES = {"m": "mass_kg", "k": "spring_stiffness_N_per_m", "ka": "actuator_stiffness_N_per_m",
                      "Da": "actuator_damping_Ns_per_m", "gain": "input_gain_N_per_unit"}


def single_mount_frf(p: SingleMountRig, freqs_hz: np.ndarray, input: str = "force", output: str = "accel") -> np.ndarray:
    """FRF of the single-mount rig, complex, shape (nf,).

    ``force`` -> ``disp``: 1 / (m s^2 + Da s + k + ka) [m/N]; ``force`` -> ``accel``: s^2 times
    that [m/s^2/N]; ``base_accel`` -> ``accel``: the transmissibility (Da s + k + ka) / (m s^2 +
    Da s + k + ka) [-]; ``base_accel`` -> ``disp``: that over s^2 [m / (m/s^2)].
    """
    if input not in RIG_INPUTS or output not in RIG_OUTPUTS:
        raise ValueError(f"single-mount rig: input must be one of {RIG_INPUTS}, output one of {RIG_OUTPUTS}; "
                         f"got {input!r} -> {output!r}")
    s = 2j * np.pi * np.asarray(freqs_hz, float)
    ktot = p.spring_stiffness_N_per_m + p.actuator_stiffness_N_per_m
    Z = p.mass_kg * s**2 + p.actuator_damping_Ns_per_m * s + ktot
    num = p.input_gain_N_per_unit if input == "force" else (p.actuator_damping_Ns_per_m * s + ktot)
    H = num / Z  # displacement per force, or per base displacement
    if input == "base_accel":
        H = H / s**2 if output == "disp" else H  # per base acceleration; accel/accel = disp/disp
        return H
    return s**2 * H if output == "accel" else H


@dataclass(frozen=True)
class RigFit:
    """A fitted rig: the parameters and the generic fit's statistics."""

    params: object
    names: tuple[str, ...]
    values: dict[str, float]
    std: dict[str, float]
    fit: FitResult

    @property
    def corr(self) -> np.ndarray:
        return self.fit.corr


def _fit_dataclass(p0, field_of: dict[str, str], names: Sequence[str], freqs: np.ndarray, H: np.ndarray, frf_fn,
                   weights, bounds_lo: dict[str, float] | None = None) -> RigFit:
    names = tuple(names)
    for n in names:
        if n not in field_of:
            raise ValueError(f"unknown rig parameter {n!r}; known: {', '.join(field_of)}")
    x0 = np.array([float(getattr(p0, field_of[n])) for n in names])
    scale = np.where(x0 != 0, np.abs(x0), 1.0)

    lo = [(bounds_lo or {}).get(n, 0.0) for n in names]

    def params_of(x: np.ndarray):
        # Finite differences may step a hair below a bound of 0 (an inductance of -1e-10 H).
        return replace(p0, **{field_of[n]: max(float(v), b) for n, v, b in zip(names, x, lo)})

    hi = [np.inf] * len(names)
    res = fit_frf_model(np.asarray(H), lambda x: frf_fn(params_of(x), freqs), x0, names=names, weights=weights,
                        bounds=(lo, hi), scale=scale)
    return RigFit(params=params_of(res.values), names=names, values=dict(zip(names, map(float, res.values))),
                  std=dict(zip(names, map(float, res.std))), fit=res)


def fit_single_mount(freqs_hz: np.ndarray, H: np.ndarray, p0: SingleMountRig, names: Sequence[str] = ("m", "k", "Da"),
                     input: str = "force", output: str = "accel", weights: np.ndarray | None = None) -> RigFit:
    """Fit the single-mount rig to a measured FRF.

    Parameters
    ----------
    freqs_hz, H : ndarray, shape (nf,)
        Measured FRF (input / output as in :func:`single_mount_frf`).
    p0 : SingleMountRig
        Start values; parameters not in ``names`` stay fixed at them.
    names : sequence of str
        Any of ``m``, ``k``, ``ka``, ``Da``, ``gain`` -- but not ``k`` and ``ka`` together: in
        parallel on one mount only k + ka is identifiable; nor ``m`` and ``gain`` together under
        force input: the FRF is gain / (m s^2 + Da s + k + ka), so only ratios to m are in it. From base excitation (a ratio of motions)
        only (k + ka) / m and Da / m are: fix m there.
    weights : ndarray, optional
        Real weights per line (default: relative error, 1 / |H|).

    Raises
    ------
    ValueError
        For an unidentifiable choice of parameters.
    """
    names = tuple(names)
    if "k" in names and "ka" in names:
        raise ValueError("single-mount rig: k and ka act in parallel, only k + ka is identifiable; fit one of them")
    if input == "force" and "m" in names and "gain" in names:
        raise ValueError("single-mount rig: with force input only gain / m, k / m and Da / m are identifiable; "
                         "fix m (weigh it, or use 1 in normalised units) or the input gain")
    if input == "base_accel" and "m" in names and len(names) > 1:
        raise ValueError("single-mount rig: base excitation gives only (k + ka) / m and Da / m; fix m (weigh it)")
    return _fit_dataclass(p0, SINGLE_MOUNT_NAMES, names, np.asarray(freqs_hz, float), H,
                          lambda p, f: single_mount_frf(p, f, input, output), weights)


@dataclass(frozen=True)
class ActuatorRig:
    """Moving-coil actuator on its test rig (seed section 4.3, Fig. 10, eqs. 27-31).

    Attributes
    ----------
    moving_mass_kg : float
        m_a, all moving parts [kg] (seed: 0.34275, weighed).
    stiffness_N_per_m : float
        k_a of the suspension [N/m] (seed: 10.2 N/mm).
    damping_Ns_per_m : float
        d_a [N s/m] (seed: 20.7).
    force_constant_N_per_A : float
        C2, force per coil current [N/A] (eq. 29). The seed prints 1.47e3 "N/mA", a unit that is
        not plausible (seed-notes item 6); the default is only a starting value.
    back_emf_V_s_per_m : float
        C1, back-EMF constant [V s/m] (eq. 27; the seed assumes 0).
    resistance_ohm : float
        Coil resistance R [Ohm] (seed: 6.34, measured).
    inductance_H : float
        Coil inductance L [H] (the seed neglects it; the coil pole is at R / (2 pi L)).
    """

    moving_mass_kg: float = 0.34275
    stiffness_N_per_m: float = 10200.0
    damping_Ns_per_m: float = 20.7
    force_constant_N_per_A: float = 14.7
    back_emf_V_s_per_m: float = 0.0
    resistance_ohm: float = 6.34
    inductance_H: float = 0.0

    def __post_init__(self) -> None:
        for key, value in asdict(self).items():
            positive = key in ("moving_mass_kg", "resistance_ohm")
            if not np.isfinite(value) or value < 0 or (positive and value == 0):
                raise ValueError(f"non-physical actuator-rig parameter {key}={value!r}")

    @property
    def coil_pole_hz(self) -> float:
        """R / (2 pi L) [Hz], infinite without inductance."""
        return float("inf") if self.inductance_H == 0 else self.resistance_ohm / (2 * np.pi * self.inductance_H)


ACTUATOR_NAMES = {"ma": "moving_mass_kg", "ka": "stiffness_N_per_m", "da": "damping_Ns_per_m",
                  "C2": "force_constant_N_per_A", "C1": "back_emf_V_s_per_m", "R": "resistance_ohm",
                  "L": "inductance_H"}


def actuator_frf(p: ActuatorRig, freqs_hz: np.ndarray) -> np.ndarray:
    """F_a / U_a of eq. (31) [N/V], complex, shape (nf,)."""
    s = 2j * np.pi * np.asarray(freqs_hz, float)
    m, k, d = p.moving_mass_kg, p.stiffness_N_per_m, p.damping_Ns_per_m
    C1, C2, R, L = p.back_emf_V_s_per_m, p.force_constant_N_per_A, p.resistance_ohm, p.inductance_H
    den = m * L * s**3 + (R * m + d * L) * s**2 + (d * R + C1 * C2 + k * L) * s + k * R
    return -m * C2 * s**2 / den


@dataclass(frozen=True)
class StageRig:
    """A positioning stage: a mass on a guide without a spring, m x'' + D x' = g u.

    It has no static equilibrium (a free mass drifts away under any force offset), so it is
    recorded in closed loop; the position loop is the rig file's ``stage.controller``
    (:mod:`avis.tools.identification.stage_fit`).

    Attributes
    ----------
    mass_kg : float
        Moving mass m [kg].
    damping_Ns_per_m : float
        Viscous friction D [N s/m].
    input_gain_N_per_unit : float
        Force per unit of the recorded input (amplifier and motor force constant).
    """

    mass_kg: float = 1.0
    damping_Ns_per_m: float = 0.0
    input_gain_N_per_unit: float = 1.0

    def __post_init__(self) -> None:
        for key, value in asdict(self).items():
            if not np.isfinite(value) or value < 0 or (key != "damping_Ns_per_m" and value == 0):
                raise ValueError(f"non-physical stage parameter {key}={value!r}")


STAGE_NAMES = {"m": "mass_kg", "D": "damping_Ns_per_m", "gain": "input_gain_N_per_unit"}


def rig_from_config(rig) -> "SingleMountRig | ActuatorRig | StageRig":
    """The nominal rig of a validated rig file (:class:`avis.config.RigConfig`)."""
    s = rig.section
    if rig.kind == "stage":
        return StageRig(mass_kg=s["mass_kg"], damping_Ns_per_m=s["damping_Ns_per_m"],
                        input_gain_N_per_unit=s["input_gain_N_per_unit"])
    if rig.kind == "single_mount":
        return SingleMountRig(mass_kg=s["mass_kg"], spring_stiffness_N_per_m=s["spring_stiffness_N_per_m"],
                              actuator_stiffness_N_per_m=s["actuator_stiffness_N_per_m"],
                              actuator_damping_Ns_per_m=s["actuator_damping_Ns_per_m"],
                              input_gain_N_per_unit=s["input_gain_N_per_unit"])
    return ActuatorRig(moving_mass_kg=s["moving_mass_kg"], stiffness_N_per_m=s["stiffness_N_per_m"],
                       damping_Ns_per_m=s["damping_Ns_per_m"], force_constant_N_per_A=s["force_constant_N_per_A"],
                       back_emf_V_s_per_m=s["back_emf_V_s_per_m"], resistance_ohm=s["resistance_ohm"],
                       inductance_H=s["inductance_H"])


@dataclass(frozen=True)
class ActuatorFit(RigFit):
    """An actuator-rig fit, with the decision about the coil inductance.

    Attributes
    ----------
    coil_pole_detected : bool
        True when adding L improved the fit significantly (F-test, ``p_value``).
    p_value : float
        Of the F-test of the fit with L against the fit without it (nan when not tested).
    """

    coil_pole_detected: bool = False
    p_value: float = float("nan")


def fit_actuator(freqs_hz: np.ndarray, H: np.ndarray, p0: ActuatorRig, names: Sequence[str] = ("ka", "da", "C2"),
                 coil: str = "auto", weights: np.ndarray | None = None, alpha: float = 1e-3) -> ActuatorFit:
    """Fit eq. (31) to a measured force/voltage FRF.

    Parameters
    ----------
    freqs_hz, H : ndarray, shape (nf,)
        Measured F_a / U_a [N/V].
    p0 : ActuatorRig
        Start values; m_a and R are normally the measured ones and stay fixed.
    names : sequence of str
        Parameters to fit among ``ma``, ``ka``, ``da``, ``C2``, ``C1``, ``R``, ``L`` (default
        the seed's k_a, d_a, C2). ``ma`` together with both ``ka`` and ``da`` is refused: only
        their ratios to m_a are in the data.
    coil : str
        ``auto``: fit without and with the inductance L and keep L when the F-test says the
        improvement is significant at ``alpha`` (the data show the coil pole); ``with`` or
        ``without`` to decide beforehand.
    weights : ndarray, optional
        Real weights per line (default relative error).

    Returns
    -------
    ActuatorFit
    """
    names = tuple(n for n in names if n != "L")
    if "ma" in names and "ka" in names and "da" in names:
        raise ValueError("actuator rig: F/U depends on ka/ma and da/ma only (eq. 31 divided by ma); weigh ma and "
                         "fit ka, da, C2")
    if "C2" in names and "R" in names:
        raise ValueError("actuator rig: C2 and R enter as C2/R without inductance; measure R and fit C2")
    if coil not in ("auto", "with", "without"):
        raise ValueError(f"coil must be auto, with or without, got {coil!r}")
    f = np.asarray(freqs_hz, float)
    H = np.asarray(H)
    lo = {"L": 0.0}
    base = None
    if coil in ("auto", "without"):
        base = _fit_dataclass(p0, ACTUATOR_NAMES, names, f, H, actuator_frf, weights, lo)
        if coil == "without":
            return ActuatorFit(**base.__dict__)
    # Start L where the pole would sit at a tenth above the top line, if p0 has none.
    start = p0 if p0.inductance_H > 0 else replace(p0, inductance_H=p0.resistance_ohm / (2 * np.pi * 2 * f.max()))
    if base is not None:
        start = replace(cast(ActuatorRig, base.params), inductance_H=start.inductance_H)
    full = _fit_dataclass(start, ACTUATOR_NAMES, names + ("L",), f, H, actuator_frf, weights, lo)
    if base is None:
        return ActuatorFit(**full.__dict__, coil_pole_detected=True)
    # F-test of nested least squares: the extra parameter must explain more than noise does.
    n = base.fit.n_residuals
    rss0 = base.fit.chi2_after * (n - len(names)) / 2
    rss1 = full.fit.chi2_after * (n - len(names) - 1) / 2
    F = (rss0 - rss1) / max(rss1 / (n - len(names) - 1), 1e-300)
    p = float(scipy.stats.f.sf(F, 1, n - len(names) - 1)) if F > 0 else 1.0
    if p < alpha:
        return ActuatorFit(**full.__dict__, coil_pole_detected=True, p_value=p)
    return ActuatorFit(**base.__dict__, coil_pole_detected=False, p_value=p)
