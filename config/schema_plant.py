"""Schema of the physical sections of a payload file: geometry, mass, springs, actuators, sensors."""
from __future__ import annotations

from avis.config.schema import Field, Section

GEOMETRY = Section(
    {
        "L1_m": Field("float", "spring spacing along x [m] (seed 0.348)", gt=0, le=10),
        "L2_m": Field("float", "spring spacing along y [m] (seed 0.300)", gt=0, le=10),
        "a_m": Field("float", "actuator distance from its spring along x [m] (seed 0.055)", gt=0),
    },
    doc="plate geometry, seed section 4.1",
)

MASS = Section(
    {
        "mass_kg": Field("float", "suspended mass m [kg]", gt=0),
        "inertia_xx_kgm2": Field("float", "J_xx about the centre of mass [kg m^2]", gt=0),
        "inertia_yy_kgm2": Field("float", "J_yy about the centre of mass [kg m^2]", gt=0),
        "com_x_m": Field("float", "centre of mass offset along x [m]", required=False, default=0.0),
        "com_y_m": Field("float", "centre of mass offset along y [m]", required=False, default=0.0),
    },
    doc="suspended mass and inertia, seed sections 4.1 and 4.4",
)

SPRINGS = Section(
    {
        "law": Field("str", "working-point law: constant or logarithmic", required=False, default="constant",
                     choices=("constant", "logarithmic")),
        "stiffness_N_per_m": Field("float", "k at the reference load [N/m]", gt=0),
        "reference_load_N": Field("float", "static load per spring where k applies [N]", required=False,
                                  default=None, gt=0, nullable=True),
        "slope_N_per_m": Field("float", "dk / d ln(F) of the logarithmic law [N/m]", required=False, default=0.0),
    },
    doc="passive mounts, seed section 4.2",
)

ACTUATORS = Section(
    {
        "stiffness_N_per_m": Field("float", "actuator suspension stiffness ka [N/m]", ge=0),
        "damping_Ns_per_m": Field("float", "actuator damping Da [N s/m]", ge=0),
        "force_limit_N": Field("float", "largest force an amplifier may be commanded [N] (at most the "
                               "amplifiers' 100 N rating)", required=False, default=20.0, gt=0, le=100.0),
        "slew_limit_N_per_s": Field("float", "largest rate of change of a commanded force [N/s]", required=False,
                                    default=20000.0, gt=0, le=1e6),
        "newton_per_volt": Field("float", "amplifier + actuator force constant [N/V] (seed-notes item 6)",
                                 required=False, default=1.0, gt=0),
    },
    doc="electrodynamic actuators, seed eq. (14) and section 4.3",
)

SENSORS = Section(
    {
        "range_m_per_s2": Field("float", "full-scale range of each accelerometer [m/s^2]", required=False,
                                default=20.0, gt=0, le=1000),
        "noise_m_per_s2_rms": Field("float", "broadband noise of each accelerometer [m/s^2 rms]", required=False,
                                    default=1e-4, ge=0),
        # Defaults: a good MEMS (or piezo-electric with charge amplifier) accelerometer, the values
        # of hil_tests/test_sensor_lowfreq.py; avis design states the force they cost at low
        # frequency (avis.controllers.noise_force).
        "flicker_m_per_s2_per_sqrt_hz": Field("float", "1/f noise amplitude density of each accelerometer at "
                                              "1 Hz [m/s^2/sqrt(Hz)]", required=False, default=1e-5, ge=0),
        "random_walk_m_per_s2_per_sqrt_s": Field("float", "bias random walk of each accelerometer: rms change of "
                                                 "its offset after t / sqrt(t) [m/s^2/sqrt(s)]", required=False,
                                                 default=1e-4, ge=0),
        "adc_bits": Field("int", "ADC resolution [bits]", required=False, default=24, ge=8, le=32),
    },
    doc="collocated accelerometers, seed section 6.2.2",
    required=False,
)
