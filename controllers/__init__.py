"""Controllers: design from (plant, spec) and the real-time step objects that run them.

Decentralized skyhook loop shaping (seed 6.2.2), observer + pole placement (6.3) and LQG with
floor motion in the disturbance model, all discretized for the loop rate, checked on the
sampled loop (ZOH + one sample of delay) and realized as fused state-space step objects.

    designs = design_controllers(cfg, rate_hz=2000.0)
    ctrl = designs.make("lqg")          # DesignError if that design failed its checks
    force = ctrl.step(accel)            # preallocated ndarray(4) [N]
"""
from avis.controllers.design import Check, ControllerDesign, Designs, design_all, design_controllers, names
from avis.controllers.sampled import (DiscretePlant, LoopAnalysis, LoopMargins, analyze_controller, analyze_loop, discrete_plant,
                      zoh_plant)
from avis.controllers.registry import DesignEntry, discover, entry, register, unregister
from avis.controllers.spec import ControllerSpecs, DesignError, LoopShapingSpec, LqgSpec, ObserverSpec, specs_from_config
from avis.controllers.step import PassiveController, StepController

__all__ = [
    "names", "Check", "ControllerDesign", "Designs", "design_all", "design_controllers",
    "DiscretePlant", "LoopAnalysis", "LoopMargins", "analyze_controller", "analyze_loop", "discrete_plant",
    "zoh_plant",
    "ControllerSpecs", "DesignError", "LoopShapingSpec", "LqgSpec", "ObserverSpec", "specs_from_config",
    "PassiveController", "StepController", "DesignEntry", "entry", "register", "unregister",
]

discover()  # every built-in design and section registered: the payload schema is complete
