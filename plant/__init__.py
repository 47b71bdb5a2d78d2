"""The seed's physics and nothing else: parameters, geometry, the matrices of eq. (20), state
space, frequency responses, transmissibility, modes, working point and section 4.4's
identification. No I/O, no threads, no YAML."""
from avis.plant.geometry import (
    TWIST_PATTERN,
    actuator_points_m,
    interpolation_matrix,
    point_map,
    rigid_fit,
    sensor_to_generalized,
    spring_points_m,
    twist_residual_vector,
)
from avis.plant.identification import inertia_xx_from_pitch, inertia_yy_from_roll, spring_stiffness_from_heave
from avis.plant.modal import Mode, modes
from avis.plant.model import TableMatrices, build_matrices, mass_matrix
from avis.plant.parameters import SEED_PRE_UPDATE, SEED_UPDATED, STANDARD_GRAVITY_M_PER_S2, TableParameters
from avis.plant.response import G, G_sys, base_response, db, force_response, transmissibility
from avis.plant.springs import SpringLaw, StaticState, static_state
from avis.plant.statespace import OUTPUT_NAMES, TableStateSpace, state_space

__all__ = [
    "TWIST_PATTERN", "actuator_points_m", "interpolation_matrix", "point_map", "rigid_fit",
    "sensor_to_generalized", "spring_points_m", "twist_residual_vector",
    "inertia_xx_from_pitch", "inertia_yy_from_roll", "spring_stiffness_from_heave",
    "Mode", "modes", "TableMatrices", "build_matrices", "mass_matrix",
    "SEED_PRE_UPDATE", "SEED_UPDATED", "STANDARD_GRAVITY_M_PER_S2", "TableParameters",
    "G", "G_sys", "base_response", "db", "force_response", "transmissibility",
    "SpringLaw", "StaticState", "static_state", "OUTPUT_NAMES", "TableStateSpace", "state_space",
]
