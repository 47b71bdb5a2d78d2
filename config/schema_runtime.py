"""Schema of the ``runtime``, ``supervisor`` and ``simulation`` sections of a payload file.

Owned by the runtime (avis.runtime) and the simulated plant driver; every key optional.
"""
from __future__ import annotations

from dataclasses import asdict
from typing import Iterator, Mapping

from avis.config.schema import Field, Section
from avis.plant.effects import EFFECTS
from avis.plant.effects.registry import SchemaField

#: Longest fault / stop ramp [s]: the forces must be at zero this soon after a fault, whatever
#: the payload file says (a ramp of minutes would leave the table driven by a faulted loop).
MAX_RAMP_TIME_S = 0.2
#: Shortest one [s]: a ramp is a few ticks at least (1e-300 s was an instant force step, the
#: jolt the ramp exists to avoid; 1 ms is 2 ticks at 2 kHz, 10 at 10 kHz).
MIN_RAMP_TIME_S = 1e-3

RUNTIME = Section(
    {
        "rate_hz": Field("float", "loop rate [Hz]", required=False, default=2000.0, gt=0, le=50000),
        "spin_s": Field("float", "sleep until this long before each deadline, then spin [s]", required=False,
                        default=2e-4, ge=0, le=0.01),
        "realtime": Field("bool", "ask for SCHED_FIFO for the loop thread when the process may", required=False,
                          default=True),
        "rt_priority": Field("int", "SCHED_FIFO priority of the loop thread (1-99)", required=False, default=80,
                             ge=1, le=99),
        "lock_memory": Field("bool", "mlockall() the process when RLIMIT_MEMLOCK allows", required=False,
                             default=True),
        "cpu": Field("int", "pin the loop thread to this CPU (null: no pinning)", required=False, default=None,
                     ge=0, nullable=True),
        "jitter_window": Field("int", "ticks kept for the lateness percentiles", required=False, default=4096,
                               ge=16, le=1_000_000),
        "record_flush_s": Field("float", "the recorder flushes to the file at least this often [s]",
                                required=False, default=0.25, gt=0, le=0.5),
        "record_rotate_mb": Field("float", "start a new recording file beyond this size [MB]", required=False,
                                  default=64.0, gt=0, le=4096),
        "record_buffer_s": Field("float", "ring buffer between the loop and the recording's writer [s of "
                                          "samples]: how long a writer starved by other work on the PC may "
                                          "stall without a row lost (60 s at 2 kHz, 19 columns: 18 MB)",
                                 required=False, default=60.0, gt=0, le=600),
        "record_format": Field("str", "file format of avis run --record: csv (the interchange format) or h5 "
                                      "(the compressed HDF5 archive)", required=False, default="csv",
                               choices=("csv", "h5")),
        "record_rotate_s": Field("float", "also start a new recording file after this many seconds (null: by "
                                          "size only)", required=False, default=None, nullable=True, gt=0),
    },
    required=False,
)

SUPERVISOR = Section(
    {
        "ramp_time_s": Field("float", "time to ramp forces to zero on a fault or a stop [s of wall time]",
                             required=False, default=0.02, ge=MIN_RAMP_TIME_S, le=MAX_RAMP_TIME_S),
        "stale_ticks": Field("int", "ticks without a new sensor frame before a fault", required=False, default=3,
                             ge=1, le=100),
        "freeze_ticks": Field("int", "identical readings in a row that mean a frozen sensor",
                              required=False, default=5, ge=2, le=10000),
        "max_seq_gap": Field("int", "largest tolerated jump of the frame sequence number (lost samples)",
                             required=False, default=2, ge=1, le=100),
        "range_fraction": Field("float", "|reading| above this fraction of sensors.range_m_per_s2 is a fault",
                                required=False, default=0.99, ge=0.5, le=1),
        "saturation_time_s": Field("float", "sustained force saturation that is a fault [s]", required=False,
                                   default=0.025, gt=0, le=0.5),
        "growth_window_s": Field("float", "window of the growing-oscillation detector [s]", required=False,
                                 default=0.01, gt=0, le=0.1),
        "growth_factor": Field("float", "growth per window of the controller force envelope that counts as growing",
                               required=False, default=1.2, gt=1, le=10),
        "growth_windows": Field("int", "windows over which that growth (factor ** windows) is a fault", required=False, default=5,
                                ge=2, le=50),
        "growth_floor_fraction": Field("float", "growth below this fraction of the force limit is ignored",
                                       required=False, default=0.1, gt=0, le=0.5),
        "twist_limit_m_per_s2": Field("float", "rms rigid-body residual (twist) of the four sensors that is a "
                                      "fault, beyond the relative limit", required=False, default=0.5, gt=0, le=5.0),
        "twist_ratio": Field("float", "twist rms relative to the rigid-body rms that is a fault (one sensor alone: at most 0.577)", required=False,
                             default=0.4, gt=0, le=0.577),
        "twist_time_constant_s": Field("float", "averaging time of the twist rms [s]", required=False,
                                       default=0.05, gt=0, le=0.5),
        "timing_window_s": Field("float", "window of the timing watchdog [s]", required=False, default=5.0,
                                 ge=0.1, le=10),
        "timing_fault_fraction": Field("float", "share of the window's slots lost (skipped or overrun) that "
                                       "latches a timing fault", required=False, default=0.6, gt=0, le=0.9),
        "sensor_fallback": Field("bool", "on one lost sensor, continue with a controller that does not use it "
                                 "instead of ramping down", required=False, default=False),
        "feedforward_fade_s": Field("float", "time over which the floor feedforward's force fades in when a "
                                    "+ff mode starts and out when a floor sensor fails [s]", required=False,
                                    default=0.5, gt=0, le=10),
    },
    required=False,
)


def _effect(fields: Mapping[str, SchemaField], doc: str) -> Section:
    # Parameters are required once the effect's mapping is present; an absent mapping is off.
    return Section({key: Field(**asdict(f)) for key, f in fields.items()}, doc=doc, required=False)


class _EffectFields(Mapping[str, Section]):
    """The entries of ``simulation.effects``: one per registered effect that declares a schema
    (in its own module, avis.plant.effects), in registry order, read from the registry at every
    look-up (an effect registered after this module's import is validated too)."""

    def __init__(self) -> None:
        self._cache: dict[str, tuple[type, Section]] = {}

    def _names(self) -> list[str]:
        return [name for name, cls in EFFECTS.items() if cls.schema is not None]

    def __getitem__(self, name: str) -> Section:
        cls = EFFECTS[name] if name in self._names() else None
        if cls is None:
            raise KeyError(name)
        hit = self._cache.get(name)
        if hit is None or hit[0] is not cls:
            hit = (cls, _effect(cls.schema or {}, cls.schema_doc))
            self._cache[name] = hit
        return hit[1]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())


SIMULATION = Section(
    {
        "noise_m_per_s2_rms": Field("float", "accelerometer noise [m/s^2 rms] (null: sensors.noise_m_per_s2_rms)",
                                    required=False, default=None, ge=0, nullable=True),
        "quantize": Field("bool", "quantize readings to the ADC step of sensors.adc_bits", required=False,
                          default=None, nullable=True),
        "saturation_N": Field("float", "amplifier output limit [N] (null: actuators.force_limit_N)",
                              required=False, default=None, gt=0, nullable=True),
        "substeps": Field("int", "integration steps per sample with nonlinear effects", required=False,
                          default=None, ge=1, le=64, nullable=True),
        "floor": Section(
            {
                "kind": Field("str", "floor excitation", required=False, default=None, nullable=True,
                              choices=("random", "sine", "sweep", "none")),
                "level_m_per_s2_rms": Field("float", "floor acceleration [m/s^2 rms]", required=False, default=None,
                                            ge=0, nullable=True),
                "band_hz": Field("float_list", "band of the random floor [Hz]", required=False, default=None,
                                 length=2, gt=0, nullable=True),
                "frequency_hz": Field("float", "sine floor frequency [Hz]", required=False, default=None, gt=0,
                                      nullable=True),
                "sweep_hz": Field("float_list", "sweep start and end [Hz]", required=False, default=None, length=2,
                                  gt=0, nullable=True),
                "sweep_period_s": Field("float", "sweep repetition period [s]", required=False, default=None, gt=0,
                                        nullable=True),
                "pattern": Field("str", "common: same under all springs; independent: uncorrelated",
                                 required=False, default=None, nullable=True, choices=("common", "independent")),
                "highpass_hz": Field("float", "floor displacement high-pass (no drift) [Hz]", required=False,
                                     default=None, gt=0, nullable=True),
            },
            doc="floor (base) motion under the springs",
            required=False,
        ),
        "truth": Section(
            {name: Field("float", doc, required=False, default=None, gt=0, nullable=True) for name, doc in (
                ("spring_stiffness_N_per_m", "true k [N/m]"),
                ("actuator_stiffness_N_per_m", "true ka [N/m]"),
                ("actuator_damping_Ns_per_m", "true Da [N s/m]"),
                ("mass_kg", "true m [kg]"),
                ("inertia_xx_kgm2", "true J_xx [kg m^2]"),
                ("inertia_yy_kgm2", "true J_yy [kg m^2]"),
            )},
            doc="true plant parameters where they differ from this file",
            required=False,
        ),
        "effects": Section(_EffectFields(), doc="physics the design model leaves out (names as in the diagnosis "
                                                "contract)", required=False),
        "sensor_lowfreq": Section(
            {
                "offset_m_per_s2": Field("float_list", "offset of y1..y4, b1..b4 [m/s^2]", required=False,
                                         default=None, nullable=True, length=8),
                "drift_m_per_s2_per_s": Field("float_list", "ramp of each reading's offset [m/s^2 per s]",
                                              required=False, default=None, nullable=True, length=8),
                "random_walk_m_per_s2_per_sqrt_s": Field("float", "bias random walk [m/s^2 / sqrt(s)]",
                                                         required=False, default=None, nullable=True, ge=0),
                "flicker_m_per_s2_per_sqrt_hz": Field("float", "1/f noise density at 1 Hz [m/s^2 / sqrt(Hz)]",
                                                      required=False, default=None, nullable=True, ge=0),
                "flicker_low_hz": Field("float", "lowest corner of the 1/f noise [Hz]", required=False,
                                        default=None, nullable=True, gt=0),
            },
            doc="low-frequency accelerometer errors (avis.drivers.sim.lowfreq); none by default",
            required=False,
        ),
        "fault": Section(
            {
                "kind": Field("str", "nan, freeze, dropout, stale or range",
                              choices=("nan", "freeze", "dropout", "stale", "range")),
                "channel": Field("int", "sensor 1..4", required=False, default=1, ge=1, le=4),
                "sensor": Field("str", "plate (y1..y4) or floor (b1..b4)", required=False, default="plate",
                                choices=("plate", "floor")),
                "at_s": Field("float", "simulated time the fault starts [s]", required=False, default=0.0, ge=0),
            },
            doc="a sensor fault the sim driver injects (supervisor tests)",
            required=False,
        ),
    },
    doc="the simulated plant (avis.drivers.sim); every key optional",
    required=False,
)
