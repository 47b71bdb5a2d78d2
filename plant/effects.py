"""The catalogue of physics the design model leaves out: one home for the simulator and the diagnosis.

Every effect is a frozen dataclass whose fields are the diagnosis contract's parameter keys
(shared/docs/diagnosis-contract.md, SI units in the names), validated on construction. Class
attributes say what the simulator and the diagnosis both need to know about it:

* ``name``: the contract's effect name;
* ``per_channel``: it belongs to one sensor or actuator (field ``channel`` 1..4);
* ``nonlinear``: it makes the response depend on the excitation level (the simulator
  integrates it with sub-steps, the diagnosis linearises it per level);
* ``main``: the contract key of the main reported parameter;
* ``null``: contract values at which the effect vanishes (what "left out" means);
* ``signature``: where and how it shows in the FRF matrix (the report's evidence text).

:data:`MEASUREMENT_EFFECTS` are the acquisition's (timing offset, anti-aliasing filter): the
simulator can put them into a recording, the diagnosis fits them first, as a nuisance layer.

:data:`EFFECTS` maps names to classes; :func:`effect_from_mapping` builds one from plain data
with errors that name the effect and the key.
"""
from __future__ import annotations

import math
from dataclasses import MISSING, asdict, dataclass, fields
from typing import Any, ClassVar, Mapping

def _finite(value: float, what: str) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {value!r}")
    return value


def _positive(value: float, what: str) -> float:
    value = _finite(value, what)
    if value <= 0:
        raise ValueError(f"{what} must be > 0, got {value!r}")
    return value


#: Largest skew of one channel against the others [samples] (a multiplexer's is below one).
SKEW_LIMIT_SAMPLES = 8.0


def _channel(value: int, what: str) -> int:
    if isinstance(value, bool) or int(value) != value or not 1 <= int(value) <= 4:
        raise ValueError(f"{what} must be a channel number 1..4, got {value!r}")
    return int(value)


# --- effects -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ComOffset:
    """The true centre of mass sits at (x_m, y_m) from the plate centroid (seed frame), whatever
    the configuration says: heave and tilts couple through the mass matrix."""

    x_m: float
    y_m: float
    name: ClassVar[str] = "com_offset"
    per_channel: ClassVar[bool] = False
    nonlinear: ClassVar[bool] = False
    main: ClassVar[str] = "x_m"
    null: ClassVar[dict[str, float]] = {"x_m": 0.0, "y_m": 0.0}
    signature: ClassVar[str] = "heave and the tilts couple through the mass matrix (mass-line pattern)"

    def __post_init__(self) -> None:
        _finite(self.x_m, "com_offset.x_m")
        _finite(self.y_m, "com_offset.y_m")


@dataclass(frozen=True)
class PlateFlex:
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
    per_channel: ClassVar[bool] = False
    nonlinear: ClassVar[bool] = False
    main: ClassVar[str] = "frequency_hz"
    null: ClassVar[dict[str, float]] = {"modal_mass_kg": math.inf}
    signature: ClassVar[str] = "a resonance seen only in the twist combination y1 - y2 + y3 - y4"

    def __post_init__(self) -> None:
        _positive(self.frequency_hz, "plate_flex.frequency_hz")
        if not 0 <= _finite(self.damping_ratio, "plate_flex.damping_ratio") < 1:
            raise ValueError(f"plate_flex.damping_ratio must be in [0, 1), got {self.damping_ratio!r}")
        if self.modal_mass_kg is not None:
            _positive(self.modal_mass_kg, "plate_flex.modal_mass_kg")


@dataclass(frozen=True)
class SensorGain:
    """Accelerometer ``channel`` reads ``gain`` times the true acceleration."""

    channel: int
    gain: float
    name: ClassVar[str] = "sensor_gain"
    per_channel: ClassVar[bool] = True
    nonlinear: ClassVar[bool] = False
    main: ClassVar[str] = "gain"
    null: ClassVar[dict[str, float]] = {"gain": 1.0}
    signature: ClassVar[str] = "one row of the FRF matrix scaled at all frequencies; rigid motion leaks into twist"

    def __post_init__(self) -> None:
        object.__setattr__(self, "channel", _channel(self.channel, "sensor_gain.channel"))
        _positive(self.gain, "sensor_gain.gain")


@dataclass(frozen=True)
class ActuatorGain:
    """Actuator ``channel`` delivers ``gain`` times the commanded force."""

    channel: int
    gain: float
    name: ClassVar[str] = "actuator_gain"
    per_channel: ClassVar[bool] = True
    nonlinear: ClassVar[bool] = False
    main: ClassVar[str] = "gain"
    null: ClassVar[dict[str, float]] = {"gain": 1.0}
    signature: ClassVar[str] = "one column of the FRF matrix scaled at all frequencies"

    def __post_init__(self) -> None:
        object.__setattr__(self, "channel", _channel(self.channel, "actuator_gain.channel"))
        _positive(self.gain, "actuator_gain.gain")


@dataclass(frozen=True)
class ActuatorLag:
    """Coil inductance / amplifier bandwidth: every actuator's force is the command through a
    first-order low-pass 1 / (1 + s / (2 pi corner_hz))."""

    corner_hz: float
    name: ClassVar[str] = "actuator_lag"
    per_channel: ClassVar[bool] = False
    nonlinear: ClassVar[bool] = False
    main: ClassVar[str] = "corner_hz"
    null: ClassVar[dict[str, float]] = {"corner_hz": math.inf}
    signature: ClassVar[str] = "magnitude rolls off and phase lags towards high frequency (first order)"

    def __post_init__(self) -> None:
        _positive(self.corner_hz, "actuator_lag.corner_hz")


@dataclass(frozen=True)
class TimeDelay:
    """Transport delay ``delay_s`` between command and force (any value, fractions of a sample
    included: discretised exactly by splitting the sample interval, modified z-transform)."""

    delay_s: float
    name: ClassVar[str] = "time_delay"
    per_channel: ClassVar[bool] = False
    nonlinear: ClassVar[bool] = False
    main: ClassVar[str] = "delay_s"
    null: ClassVar[dict[str, float]] = {"delay_s": 0.0}
    signature: ClassVar[str] = "phase lag growing linearly with frequency, magnitude unchanged"

    def __post_init__(self) -> None:
        if _finite(self.delay_s, "time_delay.delay_s") < 0:
            raise ValueError(f"time_delay.delay_s must be >= 0, got {self.delay_s!r}")


@dataclass(frozen=True)
class SensorHighpass:
    """AC coupling of every plate accelerometer: first-order high-pass s / (s + 2 pi corner_hz)
    acting on the continuous signal before sampling."""

    corner_hz: float
    name: ClassVar[str] = "sensor_highpass"
    per_channel: ClassVar[bool] = False
    nonlinear: ClassVar[bool] = False
    main: ClassVar[str] = "corner_hz"
    null: ClassVar[dict[str, float]] = {"corner_hz": 0.0}
    signature: ClassVar[str] = "magnitude drop and phase lead at the low end only"

    def __post_init__(self) -> None:
        _positive(self.corner_hz, "sensor_highpass.corner_hz")


@dataclass(frozen=True)
class CubicStiffness:
    """Hardening springs: each spring's dynamic force is k d + k3 d^3, d its deflection from
    the static working point (where k is the working-point stiffness, seed section 4.2)."""

    k3_N_per_m3: float
    name: ClassVar[str] = "cubic_stiffness"
    per_channel: ClassVar[bool] = False
    nonlinear: ClassVar[bool] = True
    main: ClassVar[str] = "k3_N_per_m3"
    null: ClassVar[dict[str, float]] = {"k3_N_per_m3": 0.0}
    signature: ClassVar[str] = "resonances move up with excitation level (springs harden)"

    def __post_init__(self) -> None:
        _finite(self.k3_N_per_m3, "cubic_stiffness.k3_N_per_m3")


@dataclass(frozen=True)
class CoulombFriction:
    """Dry friction of ``force_N`` in every actuator, opposing its relative (plate - base)
    velocity. Regularised as F = -force_N v / sqrt(v^2 + v_s^2); ``stick_velocity_m_per_s``
    v_s defaults to the smallest value the integrator resolves without chatter."""

    force_N: float
    stick_velocity_m_per_s: float | None = None
    name: ClassVar[str] = "coulomb_friction"
    per_channel: ClassVar[bool] = False
    nonlinear: ClassVar[bool] = True
    main: ClassVar[str] = "force_N"
    null: ClassVar[dict[str, float]] = {"force_N": 0.0}
    signature: ClassVar[str] = "resonances more damped at low excitation level (dry friction)"

    def __post_init__(self) -> None:
        if _finite(self.force_N, "coulomb_friction.force_N") < 0:
            raise ValueError(f"coulomb_friction.force_N must be >= 0, got {self.force_N!r}")
        if self.stick_velocity_m_per_s is not None:
            _positive(self.stick_velocity_m_per_s, "coulomb_friction.stick_velocity_m_per_s")



@dataclass(frozen=True)
class PayloadResonance:
    """An instrument on its own mount on the plate: a second mass ``mass_kg`` on a spring and
    damper at the plate centroid, resonating at ``frequency_hz`` with ``damping_ratio`` when
    the plate is held. Its mass is part of the payload's configured mass: the rigid plate
    carries ``mass_kg`` less, and above the resonance the instrument decouples."""

    frequency_hz: float
    damping_ratio: float
    mass_kg: float
    name: ClassVar[str] = "payload_resonance"
    per_channel: ClassVar[bool] = False
    nonlinear: ClassVar[bool] = False
    main: ClassVar[str] = "frequency_hz"
    null: ClassVar[dict[str, float]] = {"mass_kg": 0.0}
    signature: ClassVar[str] = "a resonance and anti-resonance pair in heave (the mount's mass decouples above it)"

    def __post_init__(self) -> None:
        _positive(self.frequency_hz, "payload_resonance.frequency_hz")
        if not 0 <= _finite(self.damping_ratio, "payload_resonance.damping_ratio") < 1:
            raise ValueError(f"payload_resonance.damping_ratio must be in [0, 1), got {self.damping_ratio!r}")
        _positive(self.mass_kg, "payload_resonance.mass_kg")


@dataclass(frozen=True)
class ActuatorSaturation:
    """The amplifier or coil clips the delivered force of every actuator at +-``force_N``
    (the recorded command is what was asked for)."""

    force_N: float
    name: ClassVar[str] = "actuator_saturation"
    per_channel: ClassVar[bool] = False
    nonlinear: ClassVar[bool] = True
    main: ClassVar[str] = "force_N"
    null: ClassVar[dict[str, float]] = {"force_N": math.inf}
    signature: ClassVar[str] = "every column loses gain at the highest excitation levels (the force clips)"

    def __post_init__(self) -> None:
        _positive(self.force_N, "actuator_saturation.force_N")


@dataclass(frozen=True)
class SamplingOffset:
    """The readings are taken ``offset_samples`` later (+) or earlier (-) than the model assumes
    (ADC convention, converter latency, channel skew); part of the measurement chain."""

    offset_samples: float
    name: ClassVar[str] = "sampling_offset"
    per_channel: ClassVar[bool] = False
    nonlinear: ClassVar[bool] = False
    main: ClassVar[str] = "offset_samples"
    null: ClassVar[dict[str, float]] = {"offset_samples": 0.0}
    signature: ClassVar[str] = "phase linear in frequency on every FRF, either sign, magnitude unchanged"

    def __post_init__(self) -> None:
        v = _finite(self.offset_samples, "sampling_offset.offset_samples")
        if not -1.0 < v <= 64.0:
            raise ValueError(f"sampling_offset.offset_samples must be in (-1, 64], got {v!r}")



@dataclass(frozen=True)
class ChannelSkew:
    """Accelerometer ``channel`` is read ``offset_samples`` later (+) or earlier (-) than the
    other channels: a multiplexed converter that reads the sensors one after another, or one
    channel on a converter with a different latency.

    The reading of channel i is that channel's continuous signal shifted by tau_i, so in the
    sampled FRF row i alone is read through the chain with ``offset_samples`` more offset (for a
    band-limited signal, row i times exp(-j w tau_i)). Skew is relative: a shift common to all
    four channels is the measurement chain's ``sampling_offset``, so at most three channels carry
    one. Reported under the contract's name ``sampling_offset`` with ``channel`` set
    (:data:`CONTRACT_NAMES`).
    """

    channel: int
    offset_samples: float
    name: ClassVar[str] = "channel_skew"
    per_channel: ClassVar[bool] = True
    nonlinear: ClassVar[bool] = False
    main: ClassVar[str] = "offset_samples"
    null: ClassVar[dict[str, float]] = {"offset_samples": 0.0}
    signature: ClassVar[str] = ("one row of the FRF matrix with a phase linear in frequency against the others, "
                                "magnitude unchanged; rigid motion leaks into twist towards Nyquist")

    def __post_init__(self) -> None:
        object.__setattr__(self, "channel", _channel(self.channel, "sampling_offset.channel"))
        v = _finite(self.offset_samples, "sampling_offset.offset_samples")
        if not -SKEW_LIMIT_SAMPLES <= v <= SKEW_LIMIT_SAMPLES:
            raise ValueError(f"sampling_offset.offset_samples of one channel must be within +-{SKEW_LIMIT_SAMPLES:g} "
                             f"samples of the others, got {v!r}")


@dataclass(frozen=True)
class SensorLowpass:
    """An anti-aliasing or decimation filter in the sensor chain: Butterworth low-pass of
    ``order`` (2..8) at ``corner_hz`` on every accelerometer signal before the converter."""

    corner_hz: float
    order: int
    name: ClassVar[str] = "sensor_lowpass"
    per_channel: ClassVar[bool] = False
    nonlinear: ClassVar[bool] = False
    main: ClassVar[str] = "corner_hz"
    null: ClassVar[dict[str, float]] = {"corner_hz": math.inf}
    signature: ClassVar[str] = "magnitude falls and phase lags towards Nyquist on every FRF (a filter of order >= 2)"

    def __post_init__(self) -> None:
        _positive(self.corner_hz, "sensor_lowpass.corner_hz")
        if isinstance(self.order, bool) or int(self.order) != self.order or not 2 <= int(self.order) <= 8:
            raise ValueError(f"sensor_lowpass.order must be an integer 2..8, got {self.order!r}")
        object.__setattr__(self, "order", int(self.order))

Effect = (ComOffset | PlateFlex | SensorGain | ActuatorGain | ActuatorLag | TimeDelay | SensorHighpass
          | CubicStiffness | CoulombFriction | PayloadResonance | ActuatorSaturation | SamplingOffset | ChannelSkew
          | SensorLowpass)

#: Effect name (diagnosis contract) -> class.
EFFECTS: dict[str, type] = {cls.name: cls for cls in (
    ComOffset, PlateFlex, SensorGain, ActuatorGain, ActuatorLag, TimeDelay, SensorHighpass, CubicStiffness,
    CoulombFriction, PayloadResonance, ActuatorSaturation, SamplingOffset, ChannelSkew, SensorLowpass)}

#: Catalogue name -> the contract's effect name where they differ: a per-channel timing offset
#: is the contract's ``sampling_offset`` with ``channel`` set.
CONTRACT_NAMES: dict[str, str] = {"channel_skew": "sampling_offset"}

#: Effects of the measurement chain (plant.measurement), not of the plant: the diagnosis fits
#: them before naming physics.
MEASUREMENT_EFFECTS: tuple[str, ...] = ("sampling_offset", "sensor_lowpass")

#: Effects the linear model cannot carry: they make the plant integrate with sub-steps.
NONLINEAR_EFFECTS: tuple[str, ...] = tuple(n for n, c in EFFECTS.items() if getattr(c, "nonlinear"))


def effect_from_mapping(name: str, values: Mapping[str, Any]) -> Effect:
    """Build one effect from its name and parameters; errors name the effect and the key."""
    if name == "sampling_offset" and values.get("channel") is not None:
        # The contract's shape of a per-channel offset: {"effect": "sampling_offset", "channel": 3, ...}.
        name = "channel_skew"
    try:
        cls = EFFECTS[name]
    except KeyError:
        raise ValueError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}") from None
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



def effect_to_dict(effect: Effect) -> dict[str, Any]:
    """``{"effect": name, "channel": ..., "parameters": {...}}``, the contract's finding shape."""
    params = {k: v for k, v in asdict(effect).items() if k != "channel" and v is not None}
    return {"effect": CONTRACT_NAMES.get(effect.name, effect.name), "channel": getattr(effect, "channel", None),
            "parameters": params}
