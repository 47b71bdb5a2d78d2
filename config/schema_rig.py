"""Schema of a rig configuration file (``avis-rig/1``): the seed's single-mount and actuator rigs.

A rig file describes one test rig (seed sections 4.2 and 4.3) the way a payload file describes
the table: nominal parameters with units in their names, which recording columns hold the
input and the output, and which parameters the data may update. Normalised units are allowed
(a mass of 1 and volts in and out): the input gain then carries force per volt.
"""
from __future__ import annotations

from avis.config.schema import Field, Section

SINGLE_MOUNT = Section(
    {
        "mass_kg": Field("float", "suspended mass m [kg] (1 in normalised units)", gt=0),
        "spring_stiffness_N_per_m": Field("float", "passive spring k [N/m]", ge=0),
        "actuator_stiffness_N_per_m": Field("float", "actuator suspension ka in parallel [N/m]", required=False,
                                            default=0.0, ge=0),
        "actuator_damping_Ns_per_m": Field("float", "damping D [N s/m]", ge=0),
        "input_gain_N_per_unit": Field("float", "force per unit of the recorded input [N/unit] (1 for newtons)",
                                       required=False, default=1.0, gt=0),
        "input": Field("str", "what drives the rig: force (actuator) or base_accel (shaker under the mount)",
                       required=False, default="force", choices=("force", "base_accel")),
        "output": Field("str", "what the sensor reads: disp or accel", required=False, default="disp",
                        choices=("disp", "accel")),
        "fit": Field("str_list", "parameters the data update: m, k, ka, Da, gain", required=False,
                     default=["k", "Da", "gain"], choices=("m", "k", "ka", "Da", "gain")),
    },
    doc="single-mount rig, seed section 4.2 and eq. (14) for one corner",
    required=False,
)

ACTUATOR = Section(
    {
        "moving_mass_kg": Field("float", "m_a, all moving parts [kg] (seed 0.34275, weighed)", gt=0),
        "stiffness_N_per_m": Field("float", "k_a of the suspension [N/m]", ge=0),
        "damping_Ns_per_m": Field("float", "d_a [N s/m]", ge=0),
        "force_constant_N_per_A": Field("float", "C2 [N/A] (seed-notes item 6)", gt=0),
        "back_emf_V_s_per_m": Field("float", "C1 [V s/m] (the seed assumes 0)", required=False, default=0.0, ge=0),
        "resistance_ohm": Field("float", "coil resistance R [Ohm] (seed 6.34, measured)", gt=0),
        "inductance_H": Field("float", "coil inductance L [H] (the seed neglects it)", required=False, default=0.0,
                              ge=0),
        "fit": Field("str_list", "parameters the data update: ma, ka, da, C2, C1, R", required=False,
                     default=["ka", "da", "C2"], choices=("ma", "ka", "da", "C2", "C1", "R")),
    },
    doc="actuator rig, seed section 4.3 and eq. (31): force over coil voltage",
    required=False,
)

SIGNALS = Section(
    {
        "input": Field("str", "recording column of the input (force or voltage)", required=False, default="u1"),
        "output": Field("str", "recording column of the output", required=False, default=None, nullable=True),
        "base": Field("str", "recording column of the base acceleration (base_accel input)", required=False,
                      default=None, nullable=True),
    },
    doc="which recording columns hold the rig's signals",
    required=False,
)

RIG_SCHEMA = Section(
    {
        "format": Field("str", "must be avis-rig/1", choices=("avis-rig/1",)),
        "rig": Field("str", "short name of the rig"),
        "kind": Field("str", "single_mount or actuator", choices=("single_mount", "actuator")),
        "description": Field("str", "free text", required=False, default=""),
        "single_mount": SINGLE_MOUNT,
        "actuator": ACTUATOR,
        "signals": SIGNALS,
    }
)
