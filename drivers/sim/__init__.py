"""The simulated plant: the seed's table plus the physics its design model leaves out.

``SimulatedPlant`` (plant.py) is the core, advanced one sample per :meth:`step`, used by the
sim driver, the CAN/serial hardware emulators and the recording generator. ``SimDriver``
(driver.py, registered as ``sim``) wraps it in the driver contract. ``SimSettings`` (settings.py)
and the registered effects (avis.plant.effects, re-exported there) say what is simulated;
model.py collects the effects' ``simulate`` terms and builds the augmented continuous-time
model and its exact discretisation; floor.py makes the floor excitation;
recording.py writes open-loop recordings in the interchange format (``avis simulate``).
"""
from avis.drivers.sim.settings import (
    EFFECTS, ActuatorGain, ActuatorLag, ComOffset, CoulombFriction, CubicStiffness, FloorSettings, PlateFlex,
    SensorFault, SensorGain, SensorHighpass, SimSettings, TimeDelay, TrueParameters, effect_from_mapping,
    effect_to_dict, parse_effect, parse_truth,
)
from avis.drivers.sim.plant import SimulatedPlant

__all__ = [
    "EFFECTS", "ActuatorGain", "ActuatorLag", "ComOffset", "CoulombFriction", "CubicStiffness", "FloorSettings",
    "PlateFlex", "SensorFault", "SensorGain", "SensorHighpass", "SimSettings", "TimeDelay", "TrueParameters",
    "effect_from_mapping", "effect_to_dict", "parse_effect", "parse_truth", "SimulatedPlant",
]
