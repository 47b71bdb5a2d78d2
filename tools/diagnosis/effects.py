"""The library of physics the nominal plant model leaves out, as parametric extensions of its FRF.

Every effect of the diagnosis contract (shared/docs/diagnosis-contract.md) is a function of
frequency that modifies the collocated accelerance G_sys(s) = s^2 T_a (s^2 M + s D + K)^-1 T_a^T
of seed eq. (39) (built from eqs. 20-26 via avis.plant's point maps):

============== ============================================================ =====================
effect         what it does to H (rows = sensors y_i, columns = forces u_j)  signature
============== ============================================================ =====================
com_offset     mass matrix M = m t t^T + diag(0, Jxx, Jyy), t = [1, y, x]    heave/tilt coupling
plate_flex     + (-w^2) w w^T / (m_f (w_f^2 - w^2 + 2 j z w_f w))            twist combination only
sensor_gain    row i times g                                                 one row, broadband
actuator_gain  column j times g                                              one column, broadband
actuator_lag   all columns times 1 / (1 + j w tau), tau = 1 / (2 pi f_c)     roll-off, phase lag
time_delay     all columns times exp(-j w tau)                               phase linear in f
sensor_highpass all rows times (j f / f_c) / (1 + j f / f_c)                 low end only
channel_skew   row i read through the chain with tau_i more offset           one row's phase
cubic_stiffness spring k -> k + 3 k3 sigma_d^2 per excitation level          stiffens with level
coulomb_friction actuator damping + F_c sqrt(2/pi) / sigma_v per level       damps more at low level
============== ============================================================ =====================

The two nonlinear effects enter by statistical (equivalent) linearisation for Gaussian random
excitation: a spring force k3 d^3 has E[f d] / E[d^2] = 3 k3 sigma_d^2; a dry-friction force
F_c sign(v) has E[f v] / E[v^2] = F_c sqrt(2 / pi) / sigma_v. The rms deflection / velocity
per excitation level come from the data (:class:`LevelStats`), so these effects predict FRFs
that change with level, which no linear parameter error can.

The continuous model with the linear effects is the one the simulator integrates
(avis.plant.augmented, built once for both), evaluated through the sampled-data response
avis.plant.sampled. Internal parameters are chosen so that every effect vanishes at a finite *null* value (gain 1,
delay 0, lag time 0, ...): the diagnosis linearises around the null to rank candidates
(a score test) before fitting them. :func:`report_parameters` converts to the contract's keys.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from avis.plant import TableParameters, actuator_points_m, point_map, spring_points_m, twist_residual_vector
from avis.plant.augmented import LinearEffects, augmented_model, force_path, twist_shape
from avis.plant.effects import EFFECTS as CATALOGUE, SKEW_LIMIT_SAMPLES
from avis.plant.measurement import MeasurementChain, chain_frf

from avis.tools.identification.updating import PARAMETER_NAMES

#: The model parameters that layer 1 (parameter updating) may change, with the contract's keys
#: (the same names as model updating's, avis.tools.identification.updating.PARAMETER_NAMES).
BASE_KEYS: dict[str, str] = {k: PARAMETER_NAMES[k] for k in ("k", "ka", "Da", "m", "Jxx", "Jyy")}


@dataclass(frozen=True)
class ParamSpec:
    """One internal parameter of an effect.

    Attributes
    ----------
    key : str
        Internal name (SI unit in the name).
    null : float
        Value at which the effect vanishes (or its neutral starting value).
    lower, upper : float
        Physical bounds used by the fit.
    scale : float
        Typical magnitude of a change, for the optimiser's variable scaling.
    """

    key: str
    null: float
    lower: float
    upper: float
    scale: float


@dataclass(frozen=True)
class Effect:
    """The diagnosis's view of one catalogue effect (avis.plant.effects): how it is fitted.

    Attributes
    ----------
    name : str
        Contract name (``com_offset``, ``plate_flex``, ...).
    params : tuple of ParamSpec
        Internal parameters, first the one that switches the effect on; chosen so that the
        effect vanishes at a finite null (a score test linearises there).
    per_channel, nonlinear, main, signature
        As the catalogue says (:mod:`avis.plant.effects`).
    """

    name: str
    params: tuple[ParamSpec, ...]
    per_channel: bool
    nonlinear: bool
    main: str
    signature: str


#: Internal fit parameters of every catalogue effect (null, bounds, scale).
FIT_PARAMS: dict[str, tuple[ParamSpec, ...]] = {
    "com_offset": (ParamSpec("x_m", 0.0, -0.15, 0.15, 0.01), ParamSpec("y_m", 0.0, -0.13, 0.13, 0.01)),
    "plate_flex": (ParamSpec("inv_modal_mass_per_kg", 0.0, 0.0, 50.0, 0.05),
                   ParamSpec("frequency_hz", 300.0, 15.0, 990.0, 5.0),
                   ParamSpec("damping_ratio", 0.02, 1e-3, 0.3, 0.005)),
    "sensor_gain": (ParamSpec("gain", 1.0, 0.5, 2.0, 0.01),),
    "actuator_gain": (ParamSpec("gain", 1.0, 0.5, 2.0, 0.01),),
    "actuator_lag": (ParamSpec("lag_time_s", 0.0, 0.0, 0.02, 1e-4),),
    "time_delay": (ParamSpec("delay_s", 0.0, 0.0, 0.02, 1e-4),),
    "sensor_highpass": (ParamSpec("corner_hz", 0.0, 0.0, 30.0, 0.1),),
    "cubic_stiffness": (ParamSpec("k3_N_per_m3", 0.0, -1e13, 1e13, 1e10),),
    "coulomb_friction": (ParamSpec("force_N", 0.0, 0.0, 100.0, 0.01),),
    "payload_resonance": (ParamSpec("mass_kg", 0.0, 0.0, 10.0, 0.05),
                          ParamSpec("frequency_hz", 30.0, 2.0, 950.0, 0.5),
                          ParamSpec("damping_ratio", 0.03, 1e-3, 0.5, 0.005)),
    "actuator_saturation": (ParamSpec("inv_force_per_N", 0.0, 0.0, 20.0, 0.01),),
    "sampling_offset": (ParamSpec("offset_samples", 0.0, -0.999, 64.0, 0.01),),
    "sensor_lowpass": (ParamSpec("lag_s", 0.0, 0.0, 0.01, 2e-6),),
    "channel_skew": (ParamSpec("offset_samples", 0.0, -SKEW_LIMIT_SAMPLES, SKEW_LIMIT_SAMPLES, 0.01),),
}
if set(FIT_PARAMS) != set(CATALOGUE):  # one catalogue: the diagnosis fits every effect the simulator has
    raise ImportError(f"diagnosis fit parameters {sorted(FIT_PARAMS)} differ from the catalogue {sorted(CATALOGUE)}")

EFFECTS: dict[str, Effect] = {
    name: Effect(name, FIT_PARAMS[name], cls.per_channel, cls.nonlinear, cls.main, cls.signature)
    for name, cls in CATALOGUE.items()}


@dataclass(frozen=True)
class EffectInstance:
    """An effect with a channel (or None) and values of its internal parameters."""

    name: str
    channel: int | None
    values: Mapping[str, float]


@dataclass(frozen=True)
class LevelStats:
    """What the equivalent linearisation needs to know about each excitation level.

    Attributes
    ----------
    spring_deflection_rms_m : ndarray, shape (n_levels, 4)
        rms deflection of springs 1..4 (plate minus floor at the spring points) [m].
    actuator_velocity_rms_m_per_s : ndarray, shape (n_levels, 4)
        rms relative velocity across actuators 1..4 [m/s].
    force_rms_N : ndarray, shape (n_levels,)
        rms actuator force command of the level (mean over the four channels) [N].
    """

    spring_deflection_rms_m: np.ndarray
    actuator_velocity_rms_m_per_s: np.ndarray
    force_rms_N: np.ndarray = field(default_factory=lambda: np.zeros(1))

    @property
    def n_levels(self) -> int:
        return int(self.spring_deflection_rms_m.shape[0])


@dataclass(frozen=True)
class Geometry:
    """Point maps of one table layout, computed once (eqs. 5-12)."""

    Ts: np.ndarray  # spring points, (4, 3)
    Ta: np.ndarray  # actuator points, (4, 3)
    w: np.ndarray  # twist vector at the actuator points, (4,)
    wa_norm2: float  # |w_a|^2 of the twist shape 4 x y / (L1 L2) at the actuator points

    @staticmethod
    def of(p: TableParameters) -> "Geometry":
        pts = actuator_points_m(p.L1_m, p.L2_m, p.a_m)
        wa = twist_shape(pts, p.L1_m, p.L2_m)
        return Geometry(point_map(spring_points_m(p.L1_m, p.L2_m)), point_map(pts), twist_residual_vector(pts),
                        float(wa @ wa))


def base_values(p: TableParameters) -> dict[str, float]:
    """The layer-1 parameters of a TableParameters (mean spring stiffness for k)."""
    return {"k": p.mean_spring_stiffness_N_per_m, "ka": p.actuator_stiffness_N_per_m,
            "Da": p.actuator_damping_Ns_per_m, "m": p.mass_kg, "Jxx": p.inertia_xx_kgm2, "Jyy": p.inertia_yy_kgm2}


def frf(p: TableParameters, base: Mapping[str, float], effects: Sequence[EffectInstance], freqs_hz: np.ndarray,
        levels: LevelStats | None = None, geometry: Geometry | None = None,
        sample_rate_hz: float | None = None, adc: str = "integrating",
        chain: MeasurementChain | None = None) -> np.ndarray:
    """Collocated accelerance of the table with base parameters and effects, per level.

    Signature: ``frf(p, base, effects, freqs_hz, levels=None, geometry=None,
    sample_rate_hz=None, adc="integrating", chain=None) -> (n_levels, nf, 4, 4)``.

    Parameters
    ----------
    p : TableParameters
        Nominal table (geometry, centre of mass, per-spring stiffness pattern).
    base : mapping
        Values of k, ka, Da, m, Jxx, Jyy (keys of :data:`BASE_KEYS`) [SI]; k scales the
        nominal per-spring pattern so that its mean is ``base['k']``.
    effects : sequence of EffectInstance
    freqs_hz : ndarray, shape (nf,)
    levels : LevelStats, optional
        Needed by the nonlinear effects; the result has one slice per level (else one).
    geometry : Geometry, optional
        Precomputed point maps of ``p``.
    sample_rate_hz : float, optional
        None: the continuous model (equals avis.plant.force_response without effects).
        Given: what a runtime recording sees (as avis.tools.identification.updating.table_frf): the command
        held over each sample (zero-order hold), the sensors read before the forces are
        written, so the acceleration feedthrough appears one sample late. Delay, lag,
        high-pass and flexible mode are discretised exactly with the plant (augmented state,
        fractional delay by splitting the sample interval).
    adc : str
        How a reading relates to the continuous signal (see :func:`avis.plant.sampled.sampled_frf`):
        ``integrating`` (mean over the sample interval, avis.drivers.sim) or ``point``.
    chain : MeasurementChain, optional
        The whole measurement chain (avis.plant.measurement; its ``adc`` wins over ``adc``).
        ``sampling_offset`` and ``sensor_lowpass`` instances in ``effects`` add to it (the
        low-pass order is the chain's, default 4).

    Returns
    -------
    ndarray, shape (n_levels, nf, 4, 4)
        H[l, f, i, j] = y_i / u_j [m/s^2 / N].
    """
    g = geometry or Geometry.of(p)
    f = np.asarray(freqs_hz, dtype=float)
    ev = {e.name: e for e in effects if e.channel is None}
    n_lev = levels.n_levels if (levels is not None and any(EFFECTS[e.name].nonlinear for e in effects)) else 1
    cx, cy = p.com_x_m, p.com_y_m
    if "com_offset" in ev:
        cx, cy = ev["com_offset"].values["x_m"], ev["com_offset"].values["y_m"]
    k_springs = p.springs_N_per_m * (base["k"] / p.mean_spring_stiffness_N_per_m)
    delay = ev["time_delay"].values["delay_s"] if "time_delay" in ev else 0.0
    lag = ev["actuator_lag"].values["lag_time_s"] if "actuator_lag" in ev else 0.0
    hp = ev["sensor_highpass"].values["corner_hz"] if "sensor_highpass" in ev else 0.0
    flex = ev["plate_flex"].values if "plate_flex" in ev else None
    pay = ev["payload_resonance"].values if "payload_resonance" in ev else None
    ch = chain if chain is not None else MeasurementChain(adc=adc)
    if "sampling_offset" in ev:
        ch = ch.with_(offset_samples=ch.offset_samples + ev["sampling_offset"].values["offset_samples"])
    if "sensor_lowpass" in ev and ev["sensor_lowpass"].values["lag_s"] > 0:
        ch = ch.with_(lowpass_hz=1.0 / (2 * np.pi * ev["sensor_lowpass"].values["lag_s"]),
                      lowpass_order=ch.lowpass_order or 4)
    skews: dict[int, float] = {}
    for e in effects:
        if e.name == "channel_skew" and e.channel is not None and e.values["offset_samples"] != 0.0:
            skews[e.channel - 1] = skews.get(e.channel - 1, 0.0) + e.values["offset_samples"]
    out = np.empty((n_lev, f.size, 4, 4), dtype=complex)
    for lev in range(n_lev):
        k_i = k_springs.copy()
        c_i = None
        if "cubic_stiffness" in ev and levels is not None:
            k_i = k_i + 3.0 * ev["cubic_stiffness"].values["k3_N_per_m3"] * levels.spring_deflection_rms_m[lev] ** 2
        if "coulomb_friction" in ev and levels is not None:
            sv = np.maximum(levels.actuator_velocity_rms_m_per_s[lev], 1e-12)
            c_i = base["Da"] + ev["coulomb_friction"].values["force_N"] * math.sqrt(2.0 / math.pi) / sv
        fx = LinearEffects(
            flex_frequency_hz=flex["frequency_hz"] if flex else None,
            flex_damping_ratio=flex["damping_ratio"] if flex else 0.0,
            # Internal amplitude: inverse modal mass for the unit twist vector at the sensors;
            # the augmented model's twist coordinate is +-1 at the spring corners.
            flex_inv_modal_mass_per_kg=flex["inv_modal_mass_per_kg"] / g.wa_norm2 if flex else None,
            lag_corner_hz=1.0 / (2 * np.pi * lag) if lag > 0 else None,
            highpass_corner_hz=hp if hp > 0 else None,
            actuator_damping_Ns_per_m=tuple(c_i.tolist()) if c_i is not None else None,
            payload_frequency_hz=pay["frequency_hz"] if pay else None,
            payload_damping_ratio=pay["damping_ratio"] if pay else 0.0,
            payload_mass_kg=pay["mass_kg"] if pay else 0.0)
        try:
            pl = p.with_(spring_stiffness_N_per_m=tuple(k_i.tolist()), actuator_stiffness_N_per_m=base["ka"],
                         actuator_damping_Ns_per_m=base["Da"], mass_kg=base["m"], inertia_xx_kgm2=base["Jxx"],
                         inertia_yy_kgm2=base["Jyy"], com_x_m=cx, com_y_m=cy)
        except ValueError:  # a fit wandering into non-physical values (a softening spring below 0)
            out[lev] = np.nan
            continue
        try:
            A, B, C, Dm = force_path(augmented_model(pl, fx))
        except ValueError:  # e.g. a payload mass above the table's
            out[lev] = np.nan
            continue
        if sample_rate_hz is None:
            if skews:
                raise ValueError("channel_skew is a timing offset in samples: it needs sample_rate_hz")
            out[lev] = _continuous_frf(A, B, C, Dm, f, delay)
        else:
            out[lev] = chain_frf(A, B, C, Dm, f, sample_rate_hz, ch, delay_s=delay)
            for i, tau in skews.items():
                # Channel i's reading is its own signal shifted by tau samples: its row alone is
                # read through the chain with that much more offset (exact with the images above
                # Nyquist and the feedthrough of the held force, unlike a phase factor).
                out[lev][:, i] = chain_frf(A, B, C[i:i + 1], Dm[i:i + 1], f, sample_rate_hz,
                                           ch.with_(offset_samples=ch.offset_samples + tau), delay_s=delay)[:, 0]
        if "actuator_saturation" in ev and levels is not None:
            # Statistical linearisation of a clip at +-F for a Gaussian command of rms sigma:
            # E[f(u) u] / E[u^2] = erf(F / (sqrt 2 sigma)) (every column, per level).
            inv_f = ev["actuator_saturation"].values["inv_force_per_N"]
            sig = max(float(levels.force_rms_N[min(lev, levels.force_rms_N.size - 1)]), 1e-12)
            out[lev] *= math.erf(1.0 / (math.sqrt(2.0) * sig * inv_f)) if inv_f > 0 else 1.0
    col = np.ones(4)
    row = np.ones(4)
    for e in effects:
        if e.name == "actuator_gain":
            col[e.channel - 1] *= e.values["gain"]
        elif e.name == "sensor_gain":
            row[e.channel - 1] *= e.values["gain"]
    return out * row[None, None, :, None] * col[None, None, None, :]


def _continuous_frf(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, f: np.ndarray,
                    delay_s: float) -> np.ndarray:
    s = 2j * np.pi * f
    n = A.shape[0]
    X = np.linalg.solve(s[:, None, None] * np.eye(n) - A, np.broadcast_to(B, (f.size,) + B.shape))
    H = np.einsum("ik,fkj->fij", C, X) + D
    return H * np.exp(-s * delay_s)[:, None, None]


def null_instance(name: str, channel: int | None = None, **overrides: float) -> EffectInstance:
    """An effect at its null values (where it vanishes), with some values overridden."""
    spec = EFFECTS[name]
    vals = {ps.key: ps.null for ps in spec.params}
    vals.update(overrides)
    return EffectInstance(name, channel, vals)


def report_parameters(inst: EffectInstance, std: Mapping[str, float]) -> dict[str, dict[str, float]]:
    """Contract keys with value and std (SI units), converted from the internal parameters."""
    v = inst.values
    if inst.name == "actuator_lag":
        tau, st = v["lag_time_s"], std.get("lag_time_s", float("nan"))
        fc = 1.0 / (2 * np.pi * tau) if tau > 0 else float("inf")
        return {"corner_hz": {"value": fc, "std": fc * st / tau if tau > 0 else float("nan")},
                "lag_time_s": {"value": tau, "std": st}}
    if inst.name == "plate_flex":
        a, sa = v["inv_modal_mass_per_kg"], std.get("inv_modal_mass_per_kg", float("nan"))
        return {"frequency_hz": {"value": v["frequency_hz"], "std": std.get("frequency_hz", float("nan"))},
                "damping_ratio": {"value": v["damping_ratio"], "std": std.get("damping_ratio", float("nan"))},
                "modal_mass_kg": {"value": 1.0 / a if a > 0 else float("inf"),
                                  "std": sa / a**2 if a > 0 else float("nan")}}
    if inst.name == "actuator_saturation":
        a, sa = v["inv_force_per_N"], std.get("inv_force_per_N", float("nan"))
        return {"force_N": {"value": 1.0 / a if a > 0 else float("inf"), "std": sa / a**2 if a > 0 else float("nan")}}
    if inst.name == "sensor_lowpass":
        tau, st = v["lag_s"], std.get("lag_s", float("nan"))
        fc = 1.0 / (2 * np.pi * tau) if tau > 0 else float("inf")
        out = {"corner_hz": {"value": fc, "std": fc * st / tau if tau > 0 else float("nan")}}
        if "order" in v:
            out["order"] = {"value": float(v["order"]), "std": 0.0}
        return out
    return {k: {"value": float(val), "std": float(std.get(k, float("nan")))} for k, val in v.items()}
