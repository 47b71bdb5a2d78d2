"""The runtime's settings as frozen dataclasses, built from a validated payload file.

The payload file's ``runtime`` and ``supervisor`` sections (schema: avis.config.schema_runtime)
and the actuator and sensor limits of its ``actuators`` and ``sensors`` sections become these
objects once, off the loop thread; the loop only reads plain attributes.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from avis.config import PayloadConfig


@dataclass(frozen=True)
class RuntimeSettings:
    """How the loop runs (``runtime`` section)."""

    rate_hz: float = 2000.0
    spin_s: float = 2e-4
    realtime: bool = True
    rt_priority: int = 80
    lock_memory: bool = True
    cpu: int | None = None
    jitter_window: int = 4096
    record_flush_s: float = 0.25
    record_rotate_mb: float = 64.0
    record_buffer_s: float = 60.0
    record_format: str = "csv"
    record_rotate_s: float | None = None

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class LimitSettings:
    """What the actuators may be commanded (``actuators`` section).

    Attributes
    ----------
    force_limit_N : float
        Largest force magnitude per actuator [N].
    slew_limit_N_per_s : float
        Largest rate of change of a commanded force [N/s].
    """

    force_limit_N: float = 20.0
    slew_limit_N_per_s: float = 20000.0


@dataclass(frozen=True)
class SupervisorSettings:
    """What the supervisor checks and how it reacts (``supervisor`` section plus sensor range)."""

    ramp_time_s: float = 0.02
    stale_ticks: int = 3
    freeze_ticks: int = 5
    max_seq_gap: int = 2
    range_fraction: float = 0.99
    saturation_time_s: float = 0.025
    growth_window_s: float = 0.01
    growth_factor: float = 1.2
    growth_windows: int = 5
    growth_floor_fraction: float = 0.1
    twist_limit_m_per_s2: float = 0.5
    twist_ratio: float = 0.4
    twist_time_constant_s: float = 0.05
    timing_window_s: float = 5.0
    timing_fault_fraction: float = 0.6
    sensor_fallback: bool = False
    feedforward_fade_s: float = 0.5
    sensor_range_m_per_s2: float = 20.0


def _pick(cls: type, values: dict[str, Any], **extra: Any) -> Any:
    names = {f.name for f in fields(cls)}
    return cls(**{k: v for k, v in values.items() if k in names}, **extra)


def runtime_settings(cfg: PayloadConfig, rate_hz: float | None = None) -> RuntimeSettings:
    """The ``runtime`` section, with the loop rate overridden by ``rate_hz`` when given."""
    values = dict(cfg.section("runtime"))
    if rate_hz is not None:
        if not rate_hz > 0:
            raise ValueError(f"the loop rate must be positive, got {rate_hz} Hz")
        values["rate_hz"] = float(rate_hz)
    return _pick(RuntimeSettings, values)


def limit_settings(cfg: PayloadConfig) -> LimitSettings:
    a = cfg.section("actuators")
    return LimitSettings(force_limit_N=float(a["force_limit_N"]), slew_limit_N_per_s=float(a["slew_limit_N_per_s"]))


def supervisor_settings(cfg: PayloadConfig) -> SupervisorSettings:
    return _pick(SupervisorSettings, cfg.section("supervisor"),
                 sensor_range_m_per_s2=float(cfg.section("sensors")["range_m_per_s2"]))


def fixed_settings_changed(running: RuntimeSettings, new: PayloadConfig,
                           overridden: frozenset[str] = frozenset()) -> str | None:
    """The ``runtime`` keys ``new`` sets to other values than the loop runs with.

    The loop's rate, scheduling, memory locking, CPU, statistics window and recording buffers
    are set up once at start; a payload swap installs controllers, limits and supervisor
    settings at a tick boundary but cannot change these, so a swap whose file asks for other
    values is refused rather than silently running with the old ones. Keys the file leaves
    out ask for nothing, and so do keys the command line set (``overridden``: it wins over
    every file, at start as in a swap).

    Returns
    -------
    str or None
        ``runtime.rate_hz (2000.0 -> 1000.0), ...``, or None when nothing differs.
    """
    values = new.section("runtime")
    diff = [f"runtime.{k} ({getattr(running, k)!r} -> {values[k]!r})" for k in values
            if f"runtime.{k}" in new.lines and k not in overridden and hasattr(running, k)
            and getattr(running, k) != values[k]]
    return ", ".join(diff) or None
