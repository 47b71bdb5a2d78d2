"""Schema of a rig configuration file (``avis-rig/1``): the seed's single-mount and actuator rigs, and a stage.

A rig file describes one test rig (seed sections 4.2 and 4.3) the way a payload file describes
the table: nominal parameters with units in their names, which recording columns hold the
input and the output, and which parameters the data may update. Normalised units are allowed
(a mass of 1 and volts in and out): the input gain then carries force per volt.

A positioning stage (a mass on a guide, no spring) is its own kind rather than a single mount
with k = ka = 0: its parameters are different ones (no stiffness to fit, a position loop that
recorded it, a reference column), and a single mount keeps refusing k + ka = 0, which there is
a typo, not a stage.
"""
from __future__ import annotations

from avis.config.schema import Field, Section

#: The rig kinds, one section each.
RIG_KINDS = ("single_mount", "actuator", "stage")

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

CONTROLLER = Section(
    {
        "kp_unit_per_m": Field("float", "proportional gain: controller output per metre of position error", gt=0),
        "kd_unit_s_per_m": Field("float", "derivative gain on the position error's backward difference "
                                 "[output unit s/m]", required=False, default=0.0, ge=0),
    },
    doc=("the stage's position loop as it ran: u_k = kp e_k + kd (e_k - e_(k-1)) fs with e = r - x at the "
         "recording's rate, u held over the next sample; the reference column is signals.reference"),
    required=False,
)

STAGE = Section(
    {
        "mass_kg": Field("float", "moving mass m [kg] (1 in normalised units)", gt=0),
        "damping_Ns_per_m": Field("float", "viscous friction D [N s/m]", ge=0),
        "input_gain_N_per_unit": Field("float", "force per unit of the recorded input [N/unit] (amplifier and "
                                       "motor force constant; 1 for newtons)", required=False, default=1.0, gt=0),
        "fit": Field("str_list", "parameters the data update: m, D, gain", required=False, default=["m", "D"],
                     choices=("m", "D", "gain")),
        "controller": CONTROLLER,
    },
    doc="positioning stage: a guided mass without a spring, m x'' + D x' = g u, recorded in closed loop",
    required=False,
)

SIGNALS = Section(
    {
        "input": Field("str", "recording column of the input (force or voltage)", required=False, default="u1"),
        "output": Field("str", "recording column of the output", required=False, default=None, nullable=True),
        "base": Field("str", "recording column of the base acceleration (base_accel input)", required=False,
                      default=None, nullable=True),
        "reference": Field("str", "recording column of a stage's position reference (default r1 when the "
                           "stage's controller is given)", required=False, default=None, nullable=True),
    },
    doc="which recording columns hold the rig's signals",
    required=False,
)

RIG_SCHEMA = Section(
    {
        "format": Field("str", "must be avis-rig/1", choices=("avis-rig/1",)),
        "rig": Field("str", "short name of the rig"),
        "kind": Field("str", "single_mount, actuator or stage", choices=RIG_KINDS),
        "description": Field("str", "free text", required=False, default=""),
        "single_mount": SINGLE_MOUNT,
        "actuator": ACTUATOR,
        "stage": STAGE,
        "signals": SIGNALS,
    }
)
