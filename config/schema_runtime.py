"""Schema of the ``runtime``, ``supervisor`` and ``simulation`` sections of a payload file.

Owned by the runtime (avis.runtime) and the simulated plant driver; every key optional.
"""
from __future__ import annotations

from .schema import Field, Section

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
                                  default=64.0, gt=0),
        "record_buffer_s": Field("float", "ring buffer between the loop and the writer thread [s of samples]",
                                 required=False, default=4.0, gt=0, le=600),
    },
    required=False,
)

SUPERVISOR = Section(
    {
        "ramp_time_s": Field("float", "time to ramp forces to zero on a fault [s]", required=False, default=0.02, gt=0),
        "stale_ticks": Field("int", "ticks without a new sensor frame before a fault", required=False, default=3,
                             ge=1, le=1000),
        "freeze_ticks": Field("int", "identical readings in a row that mean a frozen sensor (0: off)",
                              required=False, default=5, ge=0, le=100000),
        "max_seq_gap": Field("int", "largest tolerated jump of the frame sequence number (lost samples)",
                             required=False, default=2, ge=1, le=1000),
        "range_fraction": Field("float", "|reading| above this fraction of sensors.range_m_per_s2 is a fault",
                                required=False, default=0.99, gt=0, le=1),
        "saturation_time_s": Field("float", "sustained force saturation that is a fault [s]", required=False,
                                   default=0.025, gt=0),
        "growth_window_s": Field("float", "window of the growing-oscillation detector [s]", required=False,
                                 default=0.01, gt=0),
        "growth_factor": Field("float", "window-to-window growth of the force envelope that counts as growing",
                               required=False, default=1.2, gt=1),
        "growth_windows": Field("int", "consecutive growing windows that are a fault", required=False, default=5,
                                ge=2, le=1000),
        "growth_floor_fraction": Field("float", "growth below this fraction of the force limit is ignored",
                                       required=False, default=0.1, gt=0, le=1),
        "twist_limit_m_per_s2": Field("float", "rms rigid-body residual (twist) of the four sensors that is a "
                                      "fault, beyond the relative limit", required=False, default=0.5, gt=0),
        "twist_ratio": Field("float", "twist rms relative to the rigid-body rms that is a fault", required=False,
                             default=0.8, gt=0),
        "twist_time_constant_s": Field("float", "averaging time of the twist rms [s]", required=False,
                                       default=0.05, gt=0),
        "sensor_fallback": Field("bool", "on one lost sensor, continue with a controller that does not use it "
                                 "instead of ramping down", required=False, default=False),
    },
    required=False,
)

SIMULATION = Section({}, required=False)
