"""The library of physics the nominal plant model leaves out, as parametric extensions of its FRF.

Every effect of the diagnosis contract (shared/docs/diagnosis-contract.md) is a function of
frequency that modifies the collocated accelerance G_sys(s) = s^2 T_a (s^2 M + s D + K)^-1 T_a^T
of seed eq. (39) (built from eqs. 20-26 via avis.plant's point maps). Each effect's own module
of the registry (avis.plant.effects.<name>) declares its fit parameters (``fit``: ParamSpec
with null, bounds, scale) and puts an instance into the FRF terms (``fit_frf``, ``fit_level``);
:func:`frf` evaluates the terms of any registered effect, :data:`FIT_MODELS` lists them. The
built-in ones:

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

from dataclasses import dataclass, field
from typing import Iterator, Mapping, Sequence

import numpy as np

from avis.plant import TableParameters, actuator_points_m, point_map, spring_points_m, twist_residual_vector
from avis.plant.augmented import LinearEffects, augmented_model, force_path, twist_shape
from avis.plant.effects import EFFECTS as CATALOGUE
from avis.plant.effects.registry import ParamSpec
from avis.plant.effects.terms import FrfTerms, LevelTerms
from avis.plant.measurement import MeasurementChain, chain_frf

from avis.tools.identification.updating import PARAMETER_NAMES

#: The model parameters that layer 1 (parameter updating) may change, with the contract's keys
#: (the same names as model updating's, avis.tools.identification.updating.PARAMETER_NAMES).
BASE_KEYS: dict[str, str] = {k: PARAMETER_NAMES[k] for k in ("k", "ka", "Da", "m", "Jxx", "Jyy")}


@dataclass(frozen=True)
class FitModel:
    """The diagnosis's view of one registered effect (avis.plant.effects): how it is fitted.

    Attributes
    ----------
    name : str
        Registry name (``com_offset``, ``plate_flex``, ...).
    params : tuple of ParamSpec
        Internal parameters, first the one that switches the effect on; chosen so that the
        effect vanishes at a finite null (a score test linearises there).
    per_channel, nonlinear, main, signature
        As the registry says (:mod:`avis.plant.effects`).
    """

    name: str
    params: tuple[ParamSpec, ...]
    per_channel: bool
    nonlinear: bool
    main: str
    signature: str


class _FitModels(Mapping[str, FitModel]):
    """Registry name -> FitModel, read from the registry at every look-up (so an effect
    registered later, a test's toy effect, is fitted too)."""

    def __init__(self) -> None:
        self._cache: dict[str, tuple[type, FitModel]] = {}

    def __getitem__(self, name: str) -> FitModel:
        cls = CATALOGUE[name]
        hit = self._cache.get(name)
        if hit is None or hit[0] is not cls:
            hit = (cls, FitModel(name, tuple(cls.fit), cls.per_channel, cls.nonlinear, cls.main, cls.signature))
            self._cache[name] = hit
        return hit[1]

    def __iter__(self) -> Iterator[str]:
        return iter(list(CATALOGUE))

    def __len__(self) -> int:
        return len(CATALOGUE)


#: The fit model of every registered effect (internal parameters with null, bounds and scale).
FIT_MODELS: Mapping[str, FitModel] = _FitModels()


def fit_params(name: str) -> tuple[ParamSpec, ...]:
    """Internal fit parameters of a registered effect."""
    return tuple(CATALOGUE[name].fit)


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
    classes = [CATALOGUE[e.name] for e in effects]
    # One instance per name of the global effects (the last wins), every instance of the
    # per-channel ones; each effect's own hooks put it into the terms (avis.plant.effects).
    ev = {e.name: e for e, c in zip(effects, classes) if e.channel is None and not c.per_channel}
    n_lev = levels.n_levels if (levels is not None and any(c.nonlinear for c in classes)) else 1
    terms = FrfTerms(com_x_m=p.com_x_m, com_y_m=p.com_y_m, wa_norm2=g.wa_norm2,
                     chain=chain if chain is not None else MeasurementChain(adc=adc))
    for e in ev.values():
        CATALOGUE[e.name].fit_frf(e.values, None, terms)
    for e, c in zip(effects, classes):
        if c.per_channel:
            c.fit_frf(e.values, e.channel, terms)
    k_springs = p.springs_N_per_m * (base["k"] / p.mean_spring_stiffness_N_per_m)
    delay, ch, skews = terms.delay_s, terms.chain, terms.skews
    out = np.empty((n_lev, f.size, 4, 4), dtype=complex)
    for lev in range(n_lev):
        lt = LevelTerms(level=lev, levels=levels, base=base, k_springs_N_per_m=k_springs.copy())
        for e in ev.values():
            CATALOGUE[e.name].fit_level(e.values, lt)
        k_i, c_i = lt.k_springs_N_per_m, lt.actuator_damping_Ns_per_m
        fx = LinearEffects(**terms.linear,
                           actuator_damping_Ns_per_m=tuple(c_i.tolist()) if c_i is not None else None)
        try:
            pl = p.with_(spring_stiffness_N_per_m=tuple(k_i.tolist()), actuator_stiffness_N_per_m=base["ka"],
                         actuator_damping_Ns_per_m=base["Da"], mass_kg=base["m"], inertia_xx_kgm2=base["Jxx"],
                         inertia_yy_kgm2=base["Jyy"], com_x_m=terms.com_x_m, com_y_m=terms.com_y_m)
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
        for gain in lt.gains:  # level-dependent factors of the whole FRF (a force clip)
            out[lev] *= gain
    return out * terms.row[None, None, :, None] * terms.col[None, None, None, :]


def _continuous_frf(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, f: np.ndarray,
                    delay_s: float) -> np.ndarray:
    s = 2j * np.pi * f
    n = A.shape[0]
    X = np.linalg.solve(s[:, None, None] * np.eye(n) - A, np.broadcast_to(B, (f.size,) + B.shape))
    H = np.einsum("ik,fkj->fij", C, X) + D
    return H * np.exp(-s * delay_s)[:, None, None]


def null_instance(name: str, channel: int | None = None, **overrides: float) -> EffectInstance:
    """An effect at its null values (where it vanishes), with some values overridden."""
    vals = {ps.key: ps.null for ps in fit_params(name)}
    vals.update(overrides)
    return EffectInstance(name, channel, vals)


def report_parameters(inst: EffectInstance, std: Mapping[str, float]) -> dict[str, dict[str, float]]:
    """Contract keys with value and std (SI units), converted from the internal parameters
    (each effect's own ``report`` hook)."""
    return CATALOGUE[inst.name].report(inst.values, std)
