"""The registry of physics the design model leaves out: one module per effect, one home for all.

Every module of this package (other than :mod:`~avis.plant.effects.registry`,
:mod:`~avis.plant.effects.terms` and :mod:`~avis.plant.effects.validate`) declares one effect:
a frozen dataclass whose fields are the diagnosis contract's parameter keys
(shared/docs/diagnosis-contract.md, SI units in the names), validated on construction, with
everything the system knows of it (registry.EffectBase): names and flags, signature text, its
payload-file schema entry, the concealed-effect generator's standard size, its realisation in
the time-domain simulator (SimTerms, PointForce) and, separately, its frequency-response model
and fit parametrisation for the diagnosis (FrfTerms, LevelTerms, ParamSpec). The modules are
discovered here with pkgutil: adding an effect is adding one file.

:data:`EFFECTS` maps names to classes (live, in rank order); :func:`effect_from_mapping` builds
one from plain data with errors that name the effect and the key.
"""
from __future__ import annotations

import importlib
import pkgutil
from typing import Any

from avis.plant.effects.registry import (  # noqa: F401  (the registry API)
    EFFECTS, EffectBase, ParamSpec, SchemaField, contract_names, effect_class, effect_from_mapping, effect_to_dict,
    measurement_names, nonlinear_names, register, standard_cases, unregister,
)
from avis.plant.effects.validate import SKEW_LIMIT_SAMPLES  # noqa: F401
from avis.plant.effects.validate import channel as _channel  # noqa: F401  (the old private names)
from avis.plant.effects.validate import finite as _finite  # noqa: F401
from avis.plant.effects.validate import positive as _positive  # noqa: F401

_INFRASTRUCTURE = {"registry", "terms", "validate"}
for _mod in pkgutil.iter_modules(__path__):
    if _mod.name not in _INFRASTRUCTURE:
        importlib.import_module(f"{__name__}.{_mod.name}")

from avis.plant.effects.actuator_gain import ActuatorGain  # noqa: E402
from avis.plant.effects.actuator_lag import ActuatorLag  # noqa: E402
from avis.plant.effects.actuator_saturation import ActuatorSaturation  # noqa: E402
from avis.plant.effects.channel_skew import ChannelSkew  # noqa: E402
from avis.plant.effects.com_offset import ComOffset  # noqa: E402
from avis.plant.effects.coulomb_friction import CoulombFriction  # noqa: E402
from avis.plant.effects.cubic_stiffness import CubicStiffness  # noqa: E402
from avis.plant.effects.payload_resonance import PayloadResonance  # noqa: E402
from avis.plant.effects.plate_flex import PlateFlex  # noqa: E402
from avis.plant.effects.sampling_offset import SamplingOffset  # noqa: E402
from avis.plant.effects.sensor_gain import SensorGain  # noqa: E402
from avis.plant.effects.sensor_highpass import SensorHighpass  # noqa: E402
from avis.plant.effects.sensor_lowpass import SensorLowpass  # noqa: E402
from avis.plant.effects.time_delay import TimeDelay  # noqa: E402

#: Any effect instance (the registered classes all derive from EffectBase).
Effect = EffectBase

#: Registry name -> the contract's effect name where they differ (the built-in effects; the
#: live answer is :func:`contract_names`).
CONTRACT_NAMES: dict[str, str] = contract_names()
#: Effects of the measurement chain (plant.measurement), not of the plant: the diagnosis fits
#: them before naming physics (the built-in ones; live: :func:`measurement_names`).
MEASUREMENT_EFFECTS: tuple[str, ...] = measurement_names()
#: Effects the linear model cannot carry (built-in; live: :func:`nonlinear_names`).
NONLINEAR_EFFECTS: tuple[str, ...] = nonlinear_names()

__all__ = [
    "EFFECTS", "CONTRACT_NAMES", "MEASUREMENT_EFFECTS", "NONLINEAR_EFFECTS", "SKEW_LIMIT_SAMPLES", "Effect",
    "EffectBase", "ParamSpec", "SchemaField", "contract_names", "effect_class", "effect_from_mapping",
    "effect_to_dict", "measurement_names", "nonlinear_names", "register", "standard_cases", "unregister",
    "ActuatorGain", "ActuatorLag", "ActuatorSaturation", "ChannelSkew", "ComOffset", "CoulombFriction",
    "CubicStiffness", "PayloadResonance", "PlateFlex", "SamplingOffset", "SensorGain", "SensorHighpass",
    "SensorLowpass", "TimeDelay",
]
