"""What the simulated plant simulates: floor excitation, truth overrides and switchable physics.

The switchable physics are the effects of the registry in avis.plant.effects (one module per
effect, one home for the simulator and the diagnosis: fields named exactly as the diagnosis contract's effect table, so
a recording's ``truth`` can be compared key by key with what ``avis diagnose`` reports).
:class:`SimSettings` collects them; :meth:`SimSettings.from_config` reads the payload file's
``simulation:`` section (schema in avis.config.schema_runtime) and :func:`parse_effect` /
:func:`parse_truth` read the command line's ``NAME:key=value,...`` and ``k=...,ka=...`` forms.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar

from avis.plant import TableParameters
from avis.plant.effects import (  # noqa: F401  (re-exported)
    MEASUREMENT_EFFECTS, ActuatorSaturation, PayloadResonance, SamplingOffset, SensorLowpass,
)
from avis.plant.effects import (  # noqa: F401  (re-exported: the simulator's public names)
    EFFECTS, NONLINEAR_EFFECTS, ActuatorGain, ActuatorLag, ComOffset, CoulombFriction, CubicStiffness, Effect,
    ChannelSkew, PlateFlex, SensorGain, SensorHighpass, TimeDelay, _channel, _finite, _positive, effect_from_mapping,
    effect_to_dict,
)


from avis.drivers.sim.lowfreq import SensorLowFrequency  # noqa: E402  (re-exported)


def _number(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{what}: {text!r} is not a number") from None


def parse_effect(text: str) -> Effect:
    """Parse ``NAME:key=value,...`` (the ``--effect`` option), e.g. ``time_delay:delay_s=0.0013``.

    ``channel`` is read as an integer, everything else as a float.

    Parameters
    ----------
    text : str
        A registered effect name (or a contract name with ``channel``, e.g.
        ``sampling_offset:channel=3,...``), then after ``:`` its parameters as comma-separated
        ``key=value`` in the effect's units (the keys name them: ``delay_s``, ``corner_hz``).

    Returns
    -------
    EffectBase
        The validated effect (:func:`avis.plant.effects.effect_from_mapping`).

    Raises
    ------
    ValueError
        An item without ``=``, a key given twice, a value that is no number, a channel that is
        no integer, or what the effect itself refuses (unknown name or key, missing key).
    """
    name, sep, rest = text.strip().partition(":")
    name = name.strip()
    values: dict[str, Any] = {}
    if rest.strip():
        for item in rest.split(","):
            key, eq, val = item.partition("=")
            key = key.strip()
            if not eq or not key:
                raise ValueError(f"effect {name or text!r}: expected key=value, got {item.strip()!r}")
            if key in values:
                raise ValueError(f"effect {name}: parameter {key!r} given twice")
            num = _number(val.strip(), f"effect {name}: {key}")
            if key == "channel":
                if not math.isfinite(num) or num != int(num):
                    raise ValueError(f"effect {name}: channel must be an integer 1..4, got {val.strip()!r}")
                num = int(num)
            values[key] = num
    return effect_from_mapping(name, values)


# --- truth, floor, faults ------------------------------------------------------------------


@dataclass(frozen=True)
class TrueParameters:
    """The plant's true parameters where they differ from the payload file (None: as configured).

    Names follow the diagnosis contract's parameter-error names.
    """

    spring_stiffness_N_per_m: float | None = None
    actuator_stiffness_N_per_m: float | None = None
    actuator_damping_Ns_per_m: float | None = None
    mass_kg: float | None = None
    inertia_xx_kgm2: float | None = None
    inertia_yy_kgm2: float | None = None

    #: Short names accepted by ``--true`` (the seed's symbols).
    ALIASES: ClassVar[dict[str, str]] = {
        "k": "spring_stiffness_N_per_m", "ka": "actuator_stiffness_N_per_m", "Da": "actuator_damping_Ns_per_m",
        "m": "mass_kg", "Jxx": "inertia_xx_kgm2", "Jyy": "inertia_yy_kgm2",
    }

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None:
                lo_ok = _finite(v, f"true {f.name}") >= 0 if f.name.startswith("actuator") else v > 0
                if not lo_ok:
                    raise ValueError(f"true {f.name} must be {'>= 0' if f.name.startswith('actuator') else '> 0'}, got {v!r}")

    def apply(self, table: TableParameters) -> TableParameters:
        """The configured table with these overrides applied.

        Parameters
        ----------
        table : TableParameters
            The payload file's table.

        Returns
        -------
        TableParameters
            A copy with every field that is set here replaced (validated again by
            :meth:`TableParameters.with_`); ``table`` itself when none is set.
        """
        changes = {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}
        return table.with_(**changes) if changes else table

    def as_dict(self) -> dict[str, float]:
        """The overrides that are set, field name -> value [SI] (a recording's ``truth:``)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}


def parse_truth(text: str) -> TrueParameters:
    """Parse ``k=7282,ka=10200,Da=20.7`` (the ``--true`` option); long names work too.

    Parameters
    ----------
    text : str
        Comma-separated ``key=value``: a key is a seed symbol of :attr:`TrueParameters.ALIASES`
        (``k``, ``ka``, ``Da``, ``m``, ``Jxx``, ``Jyy``) or a field name, a value in the SI unit
        of its field name (``ka`` in N/m, not the seed's N/mm). Empty: nothing overridden.

    Returns
    -------
    TrueParameters
        The overrides given; the others None (as configured).

    Raises
    ------
    ValueError
        An unknown key or an item without ``=``, a key given twice (also as symbol and long
        name), a value that is no number or that TrueParameters refuses.
    """
    values: dict[str, float] = {}
    names = {f.name for f in fields(TrueParameters)}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        key, eq, val = item.partition("=")
        key = key.strip()
        full = TrueParameters.ALIASES.get(key, key)
        if not eq or full not in names:
            raise ValueError(f"--true: expected key=value with key one of "
                             f"{', '.join(list(TrueParameters.ALIASES) + sorted(names))}, got {item.strip()!r}")
        if full in values:
            raise ValueError(f"--true: {key} given twice")
        values[full] = _number(val.strip(), f"--true {key}")
    return TrueParameters(**values)


#: Effects integrated by the sub-stepped nonlinear path (avis.drivers.sim.nonlinear): the
#: built-in ones (the live answer is each class's ``substepped`` flag).
SUBSTEPPED = tuple(n for n, c in EFFECTS.items() if c.substepped)

FLOOR_KINDS = ("random", "sine", "sweep", "none")


@dataclass(frozen=True)
class FloorSettings:
    """Floor (base) motion under the springs, as acceleration.

    Attributes
    ----------
    kind : str
        ``random`` (Gaussian, band-limited to ``band_hz`` by a 4th-order Butterworth band-pass),
        ``sine`` (at ``frequency_hz``), ``sweep`` (logarithmic, ``sweep_hz[0]`` to ``sweep_hz[1]``
        every ``sweep_period_s``, repeating) or ``none``.
    level_m_per_s2_rms : float
        RMS floor acceleration [m/s^2] (for sine and sweep: amplitude / sqrt 2).
    pattern : str
        ``common``: the same motion under all four springs (the seed's base plate driven by one
        shaker); ``independent``: uncorrelated motion under each spring.
    highpass_hz : float
        The floor has no drift: acceleration becomes displacement through a critically damped
        second-order high-pass at this corner [Hz], far below the table's modes.
    """

    kind: str = "random"
    level_m_per_s2_rms: float = 0.01
    band_hz: tuple[float, float] = (1.0, 200.0)
    frequency_hz: float = 10.0
    sweep_hz: tuple[float, float] = (1.0, 200.0)
    sweep_period_s: float = 20.0
    pattern: str = "common"
    highpass_hz: float = 0.05

    def __post_init__(self) -> None:
        if self.kind not in FLOOR_KINDS:
            raise ValueError(f"floor kind must be one of {', '.join(FLOOR_KINDS)}, got {self.kind!r}")
        if self.pattern not in ("common", "independent"):
            raise ValueError(f"floor pattern must be common or independent, got {self.pattern!r}")
        if _finite(self.level_m_per_s2_rms, "floor.level_m_per_s2_rms") < 0:
            raise ValueError("floor.level_m_per_s2_rms must be >= 0")
        for key in ("band_hz", "sweep_hz"):
            lo, hi = (float(v) for v in getattr(self, key))
            object.__setattr__(self, key, (lo, hi))
            if not 0 < lo < hi:
                raise ValueError(f"floor.{key} must be two increasing positive frequencies, got {getattr(self, key)}")
        _positive(self.frequency_hz, "floor.frequency_hz")
        _positive(self.sweep_period_s, "floor.sweep_period_s")
        _positive(self.highpass_hz, "floor.highpass_hz")


FAULT_KINDS = ("nan", "freeze", "dropout", "stale", "range")
FAULT_SENSORS = ("plate", "floor")


@dataclass(frozen=True)
class SensorFault:
    """A sensor fault the simulated driver injects from ``at_s`` on (for supervisor tests).

    ``nan``: channel reads NaN; ``freeze``: channel repeats its last value; ``dropout``: channel
    flagged invalid (value 0); ``stale``: the whole frame stops updating (same seq, same values);
    ``range``: channel reads full scale (+range). ``sensor`` says which set fails: ``plate``
    (y1..y4) or ``floor`` (b1..b4; floor readings carry no valid flag, so a dropout reads 0, and
    ``stale`` freezes the four floor readings while the plate's go on).
    """

    kind: str
    channel: int = 1
    at_s: float = 0.0
    sensor: str = "plate"

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"fault kind must be one of {', '.join(FAULT_KINDS)}, got {self.kind!r}")
        if self.sensor not in FAULT_SENSORS:
            raise ValueError(f"fault sensor must be plate or floor, got {self.sensor!r}")
        object.__setattr__(self, "channel", _channel(self.channel, "fault.channel"))
        if _finite(self.at_s, "fault.at_s") < 0:
            raise ValueError("fault.at_s must be >= 0")


@dataclass(frozen=True)
class SimSettings:
    """Everything the simulated plant needs beyond the payload file's physics.

    Attributes
    ----------
    floor : FloorSettings
    effects : tuple of effects
        Physics the design model leaves out, any number at once (one per name, or per name and
        channel for the gain effects).
    truth : TrueParameters
        True plant parameters differing from the payload file.
    noise_m_per_s2_rms : float or None
        Accelerometer noise [m/s^2 rms]; None: the payload's ``sensors.noise_m_per_s2_rms``.
    quantize : bool
        Quantize readings to the ADC step 2 range / 2^bits of the payload's ``sensors`` section.
    saturation_N : float or None
        Amplifier output limit [N]; None: the payload's ``actuators.force_limit_N``.
    adc : str
        How the converter reads the (filtered) sensor signals: ``integrating`` (the mean over
        the interval just ended) or ``point`` (the value just before the new force acts).
    substeps : int
        Internal steps per sample when a nonlinear effect is on (linear physics is exact
        without them).
    faults : tuple of SensorFault
    sensor_lowfreq : SensorLowFrequency
        Offset, drift and 1/f noise of the accelerometers (avis.drivers.sim.lowfreq); none by default.
    """

    floor: FloorSettings = field(default_factory=FloorSettings)
    effects: tuple[Effect, ...] = ()
    truth: TrueParameters = field(default_factory=TrueParameters)
    noise_m_per_s2_rms: float | None = None
    quantize: bool = True
    saturation_N: float | None = None
    substeps: int = 2
    faults: tuple[SensorFault, ...] = ()
    adc: str = "integrating"
    sensor_lowfreq: SensorLowFrequency = field(default_factory=SensorLowFrequency)

    def __post_init__(self) -> None:
        object.__setattr__(self, "effects", tuple(self.effects))
        object.__setattr__(self, "faults", tuple(self.faults))
        seen: set[tuple[str, int | None]] = set()
        for e in self.effects:
            if type(e) not in EFFECTS.values():
                raise ValueError(f"not an effect: {e!r}")
            key = (e.name, getattr(e, "channel", None))
            if key in seen:
                where = f" on channel {key[1]}" if key[1] is not None else ""
                raise ValueError(f"effect {e.name}{where} given twice")
            seen.add(key)
        if self.noise_m_per_s2_rms is not None and _finite(self.noise_m_per_s2_rms, "noise_m_per_s2_rms") < 0:
            raise ValueError("noise_m_per_s2_rms must be >= 0")
        if self.saturation_N is not None:
            _positive(self.saturation_N, "saturation_N")
        if self.adc not in ("integrating", "point"):
            raise ValueError(f"adc must be integrating or point, got {self.adc!r}")
        if isinstance(self.substeps, bool) or int(self.substeps) != self.substeps or not 1 <= self.substeps <= 64:
            raise ValueError(f"substeps must be an integer 1..64, got {self.substeps!r}")

    def effect(self, name: str) -> tuple[Any, ...]:
        """The effects of one name (several for the per-channel gain effects). The simulator
        itself never looks effects up by name (it reads each effect's ``simulate`` terms);
        this is for callers that want one kind.

        Typed ``Any``: the class follows from the name (``"com_offset"`` gives
        :class:`~avis.plant.effects.ComOffset`s), which a string lookup cannot tell the checker.

        Parameters
        ----------
        name : str
            A registered effect name (``EffectBase.name``, e.g. ``"sensor_gain"``).

        Returns
        -------
        tuple
            The switched-on effects of that name, in the settings' order; empty when it is off
            (also for a name that is not registered).
        """
        return tuple(e for e in self.effects if e.name == name)

    @property
    def nonlinear(self) -> bool:
        """True when an effect needs the sub-stepped path (a saturation is a clip of the held force)."""
        return any(e.substepped for e in self.effects)

    def with_(self, **changes: Any) -> "SimSettings":
        """A copy with some fields changed (validated again).

        Parameters
        ----------
        **changes : Any
            New values by field name, in the fields' units (``noise_m_per_s2_rms=0.0``,
            ``floor=FloorSettings(kind="none")``).

        Returns
        -------
        SimSettings
            The copy; a value the settings refuse raises ValueError as in the constructor.
        """
        return replace(self, **changes)

    def with_effects(self, *effects: Effect) -> "SimSettings":
        """A copy with more effects switched on.

        Parameters
        ----------
        *effects : EffectBase
            Registered effects (e.g. ``TimeDelay(delay_s=1e-3)``), appended after the ones
            already on.

        Returns
        -------
        SimSettings
            The copy; an effect whose name (and channel, for a per-channel effect) is on
            already raises ValueError.
        """
        return replace(self, effects=self.effects + tuple(effects))

    @classmethod
    def from_config(cls, cfg: Any) -> "SimSettings":
        """Read a validated payload's ``simulation:`` section (all keys optional).

        Parameters
        ----------
        cfg : avis.config.PayloadConfig
            The validated payload file (schema in avis.config.schema_runtime).

        Returns
        -------
        SimSettings
            The section's floor, truth, effects (a ``gains`` list: one effect per channel whose
            gain is not 1), fault and sensor settings; defaults for what it leaves out.

        Raises
        ------
        avis.config.ConfigError
            A value the settings or an effect refuse, naming the file's line and key.
        """
        sim = dict(cfg.section("simulation") or {})
        floor = dict(sim.get("floor") or {})
        floor = {k: (tuple(v) if isinstance(v, list) else v) for k, v in floor.items() if v is not None}
        truth = {k: v for k, v in (sim.get("truth") or {}).items() if v is not None}
        effects: list[Effect] = []
        for name, values in (sim.get("effects") or {}).items():
            values = {k: v for k, v in (values or {}).items() if v is not None}
            if not values:
                continue  # section absent (the schema fills an empty mapping)
            try:
                if "gains" in values:  # several channels at once: one effect per gain != 1
                    if set(values) != {"gains"}:
                        raise ValueError("give either channel and gain, or gains (four values), not both")
                    effects.extend(effect_from_mapping(name, {"channel": c, "gain": g})
                                   for c, g in enumerate(values["gains"], start=1) if g != 1.0)
                else:
                    effects.append(effect_from_mapping(name, values))
            except ValueError as exc:
                raise cfg.error(f"simulation.effects.{name}", str(exc)) from None
        faults = []
        fault = {k: v for k, v in (sim.get("fault") or {}).items() if v is not None}
        if "kind" in fault:  # absent section: the schema fills only the optional keys
            faults.append(SensorFault(**fault))
        kwargs: dict[str, Any] = {}
        for key in ("noise_m_per_s2_rms", "saturation_N", "quantize", "substeps"):
            if sim.get(key) is not None:
                kwargs[key] = sim[key]
        lf: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v)
                              for k, v in (sim.get("sensor_lowfreq") or {}).items() if v is not None}
        try:
            return cls(floor=FloorSettings(**floor), effects=tuple(effects), truth=TrueParameters(**truth),
                       faults=tuple(faults), sensor_lowfreq=SensorLowFrequency(**lf), **kwargs)
        except ValueError as exc:
            raise cfg.error("simulation", str(exc)) from None

    def truth_dict(self) -> dict[str, Any]:
        """Effects and true parameters as plain data, for a recording's ``truth:`` key."""
        return {"effects": [effect_to_dict(e) for e in self.effects], "parameters": self.truth.as_dict(),
                "adc": self.adc}
