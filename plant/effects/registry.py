"""The registry of left-out physics: what every effect module declares, and the lookups.

An effect is a frozen dataclass (fields: the diagnosis contract's parameter keys, SI units in
the names, validated in ``__post_init__``) deriving from :class:`EffectBase` and registered with
:func:`register` at import of its own module (avis.plant.effects discovers the modules of the
package). The class says everything the system knows of the effect:

* identity: ``name`` (contract name), ``rank`` (position in every listing and in the
  diagnosis's candidate order), ``per_channel``, ``nonlinear`` (response depends on level),
  ``substepped`` (the simulator integrates a :class:`~avis.plant.effects.terms.PointForce`),
  ``measurement`` (fitted first, as the diagnosis's nuisance layer), ``acquisition`` (an effect
  of the acquisition chain, not of the plant: timing, skew, anti-aliasing filter),
  ``contract_name`` (the name reported where it differs);
* text: ``main`` (main reported key), ``null`` (contract values where it vanishes),
  ``signature`` (where it shows in the FRF matrix: the report's evidence text and the plots'
  caption);
* ``schema`` / ``schema_doc``: its entry of the payload file's ``simulation.effects``;
* ``standard``: the concealed-effect generator's standard-size values (None: not a case);
* the simulator's realisation: :meth:`EffectBase.simulate` (fills SimTerms) and
  :meth:`EffectBase.point_force` (the sub-stepper's force law);
* the diagnosis's model: ``fit`` (internal fit parameters with null, bounds and scale),
  :meth:`EffectBase.fit_frf` / :meth:`EffectBase.fit_level` (fills FrfTerms / LevelTerms),
  :meth:`EffectBase.score_grid` / :meth:`EffectBase.kernel_band` / ``max_channels`` (the
  candidate screening), :meth:`EffectBase.report` (internal parameters -> contract keys).
"""
from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, fields, is_dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Mapping, TypeVar

import numpy as np

from avis.plant.effects import validate

if TYPE_CHECKING:  # pragma: no cover
    from avis.plant.effects.terms import FrfTerms, LevelTerms, PointForce, SimTerms


@dataclass(frozen=True)
class ParamSpec:
    """One internal fit parameter of an effect.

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
class SchemaField:
    """One key of an effect's payload-file schema, as plain data (avis.config builds its Field).

    The attributes are those of avis.config.schema.Field: ``kind`` (float, int, float_list,
    ...), ``doc`` (with the unit), ``required``, ``default``, bounds ``gt``/``ge``/``lt``/``le``,
    ``choices``, ``length``, ``nullable``.
    """

    kind: str
    doc: str = ""
    required: bool = True
    default: Any = None
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple[Any, ...] | None = None
    length: int | None = None
    nullable: bool = False


def gain_schema(what: str, ratio: str) -> dict[str, SchemaField]:
    """Schema of a per-channel gain: one channel (channel + gain, the contract's form) or all
    four at once (gains)."""
    return {"channel": SchemaField("int", f"{what} 1..4", required=False, default=None, ge=1, le=4, nullable=True),
            "gain": SchemaField("float", ratio, required=False, default=None, gt=0, nullable=True),
            "gains": SchemaField("float_list", f"{ratio} for {what}s 1..4", required=False, default=None, length=4,
                                 gt=0, nullable=True)}


class EffectBase:
    """Class attributes and hooks every effect declares (module docstring); defaults: a
    global, linear, physical effect that changes nothing."""

    name: ClassVar[str]
    rank: ClassVar[int] = 1000
    per_channel: ClassVar[bool] = False
    nonlinear: ClassVar[bool] = False
    substepped: ClassVar[bool] = False
    measurement: ClassVar[bool] = False
    acquisition: ClassVar[bool] = False
    contract_name: ClassVar[str | None] = None
    main: ClassVar[str]
    null: ClassVar[dict[str, float]]
    signature: ClassVar[str]
    standard: ClassVar[dict[str, Any] | None] = None
    schema: ClassVar[dict[str, SchemaField] | None] = None
    schema_doc: ClassVar[str] = ""
    fit: ClassVar[tuple[ParamSpec, ...]] = ()
    #: At most this many channels carry the effect at once (a per-channel effect).
    max_channels: ClassVar[int] = 4

    # --- the simulator's realisation (time domain) ---------------------------------------

    def simulate(self, terms: "SimTerms") -> None:
        """Add this effect to the simulator's terms (nothing by default).

        Parameters
        ----------
        terms : SimTerms
            What the switched-on effects ask of the time-domain simulator (updated in place).
        """

    def point_force(self) -> "PointForce | None":
        """The sub-stepper's force law (``substepped`` effects only).

        Returns
        -------
        PointForce or None
            Point forces [N] as functions of the augmented model's nonlinear signals.
        """
        return None

    # --- the diagnosis's model (frequency domain) ----------------------------------------

    @classmethod
    def fit_frf(cls, values: Mapping[str, float], channel: int | None, terms: "FrfTerms") -> None:
        """Add an instance with internal parameters ``values`` to the FRF terms.

        Parameters
        ----------
        values : mapping
            Internal fit parameters (keys of ``fit``) [SI].
        channel : int or None
            Channel 1..4 of a per-channel effect, None for a global one.
        terms : FrfTerms
            The candidate's FRF terms (updated in place).
        """

    @classmethod
    def fit_level(cls, values: Mapping[str, float], terms: "LevelTerms") -> None:
        """Add its equivalent linearisation at one excitation level (nonlinear effects).

        Parameters
        ----------
        values : mapping
            Internal fit parameters [SI].
        terms : LevelTerms
            The level's spring stiffness [N/m], actuator damping [N s/m] and FRF gains
            (updated in place).
        """

    @classmethod
    def score_grid(cls, sample_rate_hz: float, force_rms_N: np.ndarray) -> list[tuple[dict[str, float],
                                                                                      dict[str, float]]] | None:
        """Finite trial values for the diagnosis's score test, where the derivative at the null
        misleads (a parameter entering nonlinearly): ``[(trial values, fit start), ...]``; None:
        the linearised (derivative) score test.

        Parameters
        ----------
        sample_rate_hz : float
            Sample rate of the recording [Hz].
        force_rms_N : ndarray
            rms force of each excitation level [N].
        """
        return None

    @classmethod
    def kernel_band(cls, values: Mapping[str, float], df_hz: float) -> tuple[float, float] | None:
        """(centre, half width) [Hz] of the lines that need the leakage kernel near this effect
        (a sharp resonance), or None.

        Parameters
        ----------
        values : mapping
            Internal fit parameters [SI].
        df_hz : float
            Line spacing of the FRF [Hz].
        """
        return None

    @classmethod
    def report(cls, values: Mapping[str, float], std: Mapping[str, float]) -> dict[str, dict[str, float]]:
        """Contract keys with value and std [SI], from the internal parameters.

        Parameters
        ----------
        values, std : mapping
            Internal fit parameters and their standard deviations [SI].

        Returns
        -------
        dict
            ``{contract key: {"value": v, "std": s}}`` (default: the internal keys as they are).
        """
        return {k: {"value": float(val), "std": float(std.get(k, float("nan")))} for k, val in values.items()}


@dataclass(frozen=True)
class ChannelGain(EffectBase):
    """A gain error of one channel (``sensor_gain``, ``actuator_gain``): fields ``channel``
    1..4 and ``gain`` > 0. A subclass names the channel arrays it scales: ``sim_gains`` (an
    array of SimTerms: the augmented model's input columns or output rows) and ``frf_factors``
    (an array of FrfTerms: the FRF's columns or rows)."""

    channel: int
    gain: float
    per_channel: ClassVar[bool] = True
    main: ClassVar[str] = "gain"
    null: ClassVar[dict[str, float]] = {"gain": 1.0}
    fit: ClassVar[tuple[ParamSpec, ...]] = (ParamSpec("gain", 1.0, 0.5, 2.0, 0.01),)
    sim_gains: ClassVar[str]
    frf_factors: ClassVar[str]

    def __post_init__(self) -> None:
        object.__setattr__(self, "channel", validate.channel(self.channel, f"{self.name}.channel"))
        validate.positive(self.gain, f"{self.name}.gain")

    def simulate(self, terms: "SimTerms") -> None:
        """Scale this channel's entry of the gains the subclass names (``sim_gains``).

        avis.plant.augmented applies ``actuator_gains`` to the input columns (delivered =
        gain x commanded force) and ``sensor_gains`` to the output rows (reading = gain x true
        acceleration) of the augmented model.

        Parameters
        ----------
        terms : SimTerms
            What the switched-on effects ask of the time-domain simulator (updated in place):
            ``terms.<sim_gains>[channel - 1]`` [-] is multiplied by ``gain``.
        """
        getattr(terms, self.sim_gains)[self.channel - 1] *= self.gain

    @classmethod
    def fit_frf(cls, values: Mapping[str, float], channel: int | None, terms: "FrfTerms") -> None:
        getattr(terms, cls.frf_factors)[channel - 1] *= values["gain"]  # type: ignore[operator]


def resonance_grid(amplitude: str, step: float, lowest_hz: float, n: int, zetas: tuple[float, ...],
                   sample_rate_hz: float, start_with_step: bool) -> list[tuple[dict[str, float], dict[str, float]]]:
    """Score-test trials of a resonance, which enters nonlinearly in frequency: the amplitude
    parameter at ``step`` on a log grid of ``n`` frequencies from ``lowest_hz`` to 0.45 x the
    sample rate [Hz], for each damping ratio; the fit starts from the trial (``start_with_step``)
    or from the same frequency with amplitude 0."""
    out = []
    for fr in np.geomspace(lowest_hz, 0.45 * sample_rate_hz, n):
        for z in zetas:
            init = {"frequency_hz": float(fr), "damping_ratio": z, amplitude: 0.0}
            trial = dict(init, **{amplitude: step})
            out.append((trial, dict(init, **{amplitude: step}) if start_with_step else init))
    return out


def lag_report(tau: float, st: float) -> dict[str, float]:
    """Corner [Hz] and its std of a first-order lag time ``tau`` [s] with std ``st`` (inf at 0)."""
    fc = 1.0 / (2 * np.pi * tau) if tau > 0 else float("inf")
    return {"value": fc, "std": fc * st / tau if tau > 0 else float("nan")}


def inverse_report(a: float, sa: float) -> dict[str, float]:
    """1 / a and its std of an inverse-parametrised quantity (inf at a = 0)."""
    return {"value": 1.0 / a if a > 0 else float("inf"), "std": sa / a**2 if a > 0 else float("nan")}


#: Effect name -> class, in registry order (live: register / unregister change it in place).
EFFECTS: dict[str, type[EffectBase]] = {}

E = TypeVar("E", bound=type[EffectBase])


def register(cls: E) -> E:
    """Register an effect class (a decorator); keeps :data:`EFFECTS` in ``rank`` order.

    Parameters
    ----------
    cls : type
        A frozen dataclass deriving from :class:`EffectBase` with a ``name`` not yet registered.

    Returns
    -------
    type
        ``cls``.

    Raises
    ------
    TypeError, ValueError
        Not an effect class; the name is taken by another class.
    """
    if not (is_dataclass(cls) and issubclass(cls, EffectBase)):
        raise TypeError(f"{cls!r} is not a dataclass deriving from EffectBase")
    name = cls.name
    if name in EFFECTS and EFFECTS[name] is not cls:
        raise ValueError(f"effect {name!r} is registered already ({EFFECTS[name].__module__})")
    if cls.substepped and not cls.nonlinear:
        raise ValueError(f"effect {name!r}: a substepped effect is nonlinear")
    items = dict(EFFECTS)
    items[name] = cls
    EFFECTS.clear()
    EFFECTS.update(sorted(items.items(), key=lambda kv: (kv[1].rank, list(items).index(kv[0]))))
    return cls


def unregister(name: str) -> None:
    """Remove an effect (tests that register a toy effect).

    Parameters
    ----------
    name : str
        Registered name.
    """
    EFFECTS.pop(name)


def effect_class(name: str) -> Any:
    """The class of a registered effect; ValueError listing the known names."""
    try:
        return EFFECTS[name]
    except KeyError:
        raise ValueError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}") from None


def contract_names() -> dict[str, str]:
    """Registry name -> the contract's effect name where they differ."""
    return {n: c.contract_name for n, c in EFFECTS.items() if c.contract_name}


def measurement_names() -> tuple[str, ...]:
    """Effects of the measurement chain (the diagnosis fits them before naming physics)."""
    return tuple(n for n, c in EFFECTS.items() if c.measurement)


def nonlinear_names() -> tuple[str, ...]:
    """Effects the linear model cannot carry."""
    return tuple(n for n, c in EFFECTS.items() if c.nonlinear)


def standard_cases() -> dict[str, dict[str, Any]]:
    """The concealed-effect generator's standard-size values of every effect that has them."""
    return {n: dict(c.standard) for n, c in EFFECTS.items() if c.standard is not None}


def effect_from_mapping(name: str, values: Mapping[str, Any]) -> Any:
    """Build one effect from its name and parameters; errors name the effect and the key.

    Parameters
    ----------
    name : str
        Registered name, or a contract name with ``channel`` (``sampling_offset`` + channel is
        ``channel_skew``).
    values : mapping
        The effect's parameters (contract keys, SI units).

    Returns
    -------
    EffectBase
        The validated effect.

    Raises
    ------
    ValueError
        Unknown effect or key, a missing key, or a value the effect refuses.
    """
    if values.get("channel") is not None:
        # The contract's shape of a per-channel variant, e.g. {"effect": "sampling_offset",
        # "channel": 3, ...}: the registered effect reported under that contract name.
        name = next((n for n, c in EFFECTS.items() if c.contract_name == name and c.per_channel), name)
    cls = effect_class(name)
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"effect {name}: unknown parameter {unknown[0]!r} (known: {', '.join(sorted(known))})")
    required = {f.name for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING}
    missing = sorted(required - set(values))
    if missing:
        raise ValueError(f"effect {name}: parameter {missing[0]!r} is missing (needs {', '.join(sorted(required))})")
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"effect {name}: {exc}") from None


def effect_to_dict(effect: Any) -> dict[str, Any]:
    """``{"effect": name, "channel": ..., "parameters": {...}}``, the contract's finding shape.

    Parameters
    ----------
    effect : EffectBase
        An effect instance.

    Returns
    -------
    dict
        Contract name, channel (or None) and the parameters that are set [SI].
    """
    params = {k: v for k, v in asdict(effect).items() if k != "channel" and v is not None}
    return {"effect": effect.contract_name or effect.name, "channel": getattr(effect, "channel", None),
            "parameters": params}
