"""Schema of the ``controllers`` section of a payload file.

Owned by the controllers (avis.controllers); every key is optional with a default so a payload
file need only state what differs. Checks that need the loop rate or several keys at once
(bandwidth below Nyquist, poles inside the unit circle, ...) are made by
:mod:`avis.controllers.spec`, which names the key in its error.
"""
from __future__ import annotations

from avis.config.schema import Field, Section


def _opt(kind: str, doc: str, default: object, **bounds: object) -> Field:
    return Field(kind, doc, required=False, default=default, **bounds)  # type: ignore[arg-type]


CONTROLLERS = Section(
    {
        "loop_shaping": Section(
            {
                "bandwidth_hz": _opt("float", "crossover of each collocated skyhook loop on the diagonal of "
                                     "G_sys [Hz]", 15.0, gt=0),
                "damping_Ns_per_m": _opt("float", "skyhook damping per actuator [N s/m]; overrides bandwidth_hz",
                                         None, gt=0, nullable=True),
                "leak_hz": _opt("float", "corner of the integrator leak and of the high-pass that blocks "
                                "accelerometer offset [Hz]", 0.2, gt=0),
                "rolloff_hz": _opt("float", "corner of the second-order low-pass above the active band [Hz]; "
                                   "null: min(500 Hz, loop rate / 4)", None, gt=0, nullable=True),
                "rolloff_damping": _opt("float", "damping ratio of the roll-off low-pass", 0.7, gt=0, le=2),
                "lead_zero_hz": _opt("float", "zero of the phase lead (1 + s/w_z)/(1 + s/w_p) around the crossover "
                                     "[Hz]; null: no lead", None, gt=0, nullable=True),
                "lead_pole_hz": _opt("float", "pole of the phase lead [Hz], above lead_zero_hz; null: no lead",
                                     None, gt=0, nullable=True),
                "tuned_for_rate_hz": _opt("float", "loop rate [Hz] the values were tuned for (avis design --tune); "
                                          "at another rate bandwidth_hz, leak_hz, lead_*_hz, rolloff_hz and "
                                          "rolloff_damping fall back to their defaults; null: use them at any rate",
                                          None, gt=0, nullable=True),
                "discretization": _opt("str", "tustin (prewarped at the crossover) or zoh", "tustin",
                                       choices=("tustin", "zoh")),
                "adapt_bandwidth": _opt("bool", "if the design at bandwidth_hz fails a check, lower the bandwidth "
                                        "in 10 % steps (at most 8) until one passes", True),
                "twist_filter": _opt("bool", "feed each loop the rigid-body fit of the four readings at its "
                                     "actuator (removes the plate's twist, seed-notes item 5)", True),
            },
            required=False,
        ),
        "observer": Section(
            {
                "observer_bandwidth_hz": _opt("float", "radius of the observer's continuous poles [Hz] "
                                              "(all at the same distance from the origin, seed 6.3.2)", 12.0, gt=0),
                "observer_damping": _opt("float", "smallest damping ratio of the observer poles", 0.7,
                                         gt=0, le=1),
                "controller_pole_ratio": _opt("float", "observer pole / controller pole ratio (seed 6.3.3: 3)",
                                              3.0, gt=1),
                "adapt_bandwidth": _opt("bool", "if the design at observer_bandwidth_hz fails a check, try radii "
                                        "0.6-1.7 times it and take the first that passes", True),
                "observer_poles_z_re": _opt("float_list", "explicit discrete observer poles, real parts "
                                            "(6 values, conjugate pairs; overrides bandwidth)", None, nullable=True,
                                            length=6),
                "observer_poles_z_im": _opt("float_list", "explicit discrete observer poles, imaginary parts",
                                            None, nullable=True, length=6),
            },
            required=False,
        ),
        "lqg": Section(
            {
                "displacement_scale_m": _opt("float", "Bryson scale of the table's absolute displacement [m]",
                                             1.0e-2, gt=0),
                "velocity_scale_m_per_s": _opt("float", "Bryson scale of the table's absolute velocity [m/s]",
                                               1.0e-3, gt=0),
                "force_scale_N": _opt("float", "Bryson scale of each actuator force [N]", 1.0, gt=0),
                "floor_corner_hz": _opt("float", "corner of the floor-motion model in the Kalman filter [Hz]",
                                        4.0, gt=0),
                "floor_accel_noise_m_per_s2": _opt("float", "intensity of the floor acceleration driving the "
                                                   "floor model [m/s^2 rms per sample]", 1.0e-4, gt=0),
                "adapt_weights": _opt("bool", "if the design fails a check, tighten velocity_scale_m_per_s "
                                      "(x0.7, x0.5, x0.35) and take the first that passes", True),
                "force_noise_N": _opt("float", "unmodelled force on each actuator [N rms per sample]", 1.0e-4,
                                      gt=0),
                "tuned_for_rate_hz": _opt("float", "loop rate [Hz] the weights were tuned for "
                                          "(controllers/tuning_lqg.py); at another rate the five tuned weights "
                                          "fall back to their defaults; null: use them at any rate", None, gt=0,
                                          nullable=True),
            },
            required=False,
        ),
        "feedforward": Section(
            {
                # 0.1 Hz: the floor sensors' bias random walk reaches the force through the double
                # integration with an rms that scales as corner^-2.5 (controllers/feedforward.py):
                # 5.7 N per actuator at 0.05 Hz (saturates with the feedback's drift force), 1.0 N
                # at 0.1 Hz, for 1e-4 m/s^2/sqrt(s); lower corners cancel better near 1-2 Hz.
                "dc_block_hz": _opt("float", "corner (double pole) of the second-order DC blocker on each floor "
                                    "reading, so a sensor offset or drift makes no lasting force [Hz]", 0.1, gt=0),
                "highpass_hz": _opt("float", "corner of the second-order high-pass that keeps the double "
                                    "integration of the floor acceleration bounded [Hz]", 0.1, gt=0),
                "highpass_damping": _opt("float", "damping ratio of that high-pass", 0.7, gt=0, le=2),
                "delay_samples": _opt("float", "loop delay from the floor sample to the force on the plate that "
                                      "the feedforward predicts over [samples]", 1.0, ge=0, le=4),
                "floor_sensor_gains": _opt("float_list", "calibration of floor sensors 1..4 (reading / true "
                                           "acceleration); the feedforward divides by it", [1.0, 1.0, 1.0, 1.0],
                                           length=4),
                "gain": _opt("float", "scale of the feedforward force (1: full cancellation of the floor's "
                             "spring and damper forces)", 1.0, ge=0, le=2),
                "discretization": _opt("str", "tustin or zoh", "tustin", choices=("tustin", "zoh")),
            },
            required=False,
        ),
    },
    doc="controller design specifications",
    required=False,
)
