"""Design specifications read from a payload's ``controllers`` section, checked against the rate.

The schema (:mod:`avis.config.schema_controllers`) checks each key alone; here the checks that
need the loop rate or several keys together are made, and each refusal is a
:class:`DesignError` naming the key (and, through the payload file, its line).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from avis.config.schema_controllers import CONTROLLERS
from avis.errors import InputError


def _default(section: str, key: str) -> Any:
    """The schema's default (the one source of truth for defaults)."""
    return CONTROLLERS.fields[section].fields[key].default  # type: ignore[union-attr]


class DesignError(InputError, ValueError):
    """A controller cannot be designed or failed its checks.

    Attributes
    ----------
    key : str or None
        Dotted configuration key the problem is about (``controllers.loop_shaping.bandwidth_hz``).
    reason : str
        The message without the location.
    """

    def __init__(self, reason: str, key: str | None = None, where: str | None = None):
        self.key, self.reason, self.where = key, reason, where
        head = f"{where}: " if where else ""
        what = f"key '{key}': " if key else ""
        super().__init__(f"{head}{what}{reason}")


@dataclass(frozen=True)
class LoopShapingSpec:
    """Decentralized skyhook loop shaping (section 6.2.2); see docs/controllers.md."""

    bandwidth_hz: float = _default("loop_shaping", "bandwidth_hz")
    damping_Ns_per_m: float | None = _default("loop_shaping", "damping_Ns_per_m")
    leak_hz: float = _default("loop_shaping", "leak_hz")
    rolloff_hz: float | None = _default("loop_shaping", "rolloff_hz")  # None: see check_specs
    rolloff_damping: float = _default("loop_shaping", "rolloff_damping")
    discretization: str = _default("loop_shaping", "discretization")
    twist_filter: bool = _default("loop_shaping", "twist_filter")
    adapt_bandwidth: bool = _default("loop_shaping", "adapt_bandwidth")


@dataclass(frozen=True)
class ObserverSpec:
    """Observer + pole-placement state feedback (sections 6.3.2-6.3.3)."""

    observer_bandwidth_hz: float = _default("observer", "observer_bandwidth_hz")
    observer_damping: float = _default("observer", "observer_damping")
    controller_pole_ratio: float = _default("observer", "controller_pole_ratio")
    adapt_bandwidth: bool = _default("observer", "adapt_bandwidth")
    observer_poles_z: tuple[complex, ...] | None = None


@dataclass(frozen=True)
class LqgSpec:
    """LQR + Kalman filter with floor motion in the disturbance model."""

    displacement_scale_m: float = _default("lqg", "displacement_scale_m")
    velocity_scale_m_per_s: float = _default("lqg", "velocity_scale_m_per_s")
    force_scale_N: float = _default("lqg", "force_scale_N")
    floor_corner_hz: float = _default("lqg", "floor_corner_hz")
    floor_accel_noise_m_per_s2: float = _default("lqg", "floor_accel_noise_m_per_s2")
    force_noise_N: float = _default("lqg", "force_noise_N")
    adapt_weights: bool = _default("lqg", "adapt_weights")


@dataclass(frozen=True)
class ControllerSpecs:
    """All three design specifications plus the sensor noise they use."""

    loop_shaping: LoopShapingSpec = LoopShapingSpec()
    observer: ObserverSpec = ObserverSpec()
    lqg: LqgSpec = LqgSpec()
    sensor_noise_m_per_s2_rms: float = 1.0e-4


KEY = "controllers"

#: Roll-off corner when ``loop_shaping.rolloff_hz`` is not given (capped at rate / 4) [Hz].
AUTO_ROLLOFF_HZ = 500.0


def specs_from_config(cfg: Any, rate_hz: float) -> ControllerSpecs:
    """Read and check the ``controllers`` section of a :class:`avis.config.PayloadConfig`.

    Raises
    ------
    DesignError
        Naming the key, for specs that cannot work at ``rate_hz`` (a corner beyond Nyquist,
        a discrete pole on or outside the unit circle, ...).
    """
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise DesignError(f"loop rate must be a positive number of Hz, got {rate_hz}", "runtime.rate_hz")
    c = cfg.section("controllers")
    sensors = cfg.section("sensors") if "sensors" in cfg.values else {}
    noise = float(sensors.get("noise_m_per_s2_rms", 1.0e-4) or 1.0e-4)
    ls = LoopShapingSpec(**c["loop_shaping"])
    ob_raw = dict(c["observer"])
    re, im = ob_raw.pop("observer_poles_z_re"), ob_raw.pop("observer_poles_z_im")
    poles = _explicit_poles(cfg, re, im)
    ob = ObserverSpec(**ob_raw, observer_poles_z=poles)
    lq = LqgSpec(**c["lqg"])
    return check_specs(ControllerSpecs(ls, ob, lq, noise), rate_hz, cfg)


def _err(cfg: Any, key: str, message: str) -> DesignError:
    where = cfg.where(key) if cfg is not None and hasattr(cfg, "where") else None
    return DesignError(message, key, where)


def _explicit_poles(cfg: Any, re: list[float] | None, im: list[float] | None) -> tuple[complex, ...] | None:
    key = f"{KEY}.observer.observer_poles_z"
    if re is None and im is None:
        return None
    if re is None or im is None:
        missing = "re" if re is None else "im"
        raise _err(cfg, f"{key}_{missing}", "is needed too: give real and imaginary parts together")
    poles = tuple(complex(a, b) for a, b in zip(re, im))
    return poles


def check_specs(specs: ControllerSpecs, rate_hz: float, cfg: Any = None) -> ControllerSpecs:
    """Check specs against the loop rate; returns them unchanged or raises :class:`DesignError`."""
    nyq = rate_hz / 2.0
    ls = specs.loop_shaping
    base = f"{KEY}.loop_shaping"
    if ls.rolloff_hz is None:
        # Not given: 500 Hz, or a quarter of the rate for slow loops (never at Nyquist).
        ls = dataclasses.replace(ls, rolloff_hz=min(AUTO_ROLLOFF_HZ, rate_hz / 4.0))
        specs = dataclasses.replace(specs, loop_shaping=ls)
    assert ls.rolloff_hz is not None
    for name in ("bandwidth_hz", "leak_hz", "rolloff_hz"):
        v = getattr(ls, name)
        if not (np.isfinite(v) and v > 0):
            raise _err(cfg, f"{base}.{name}", f"must be a positive frequency, got {v}")
        if v >= nyq:
            raise _err(cfg, f"{base}.{name}", f"{v} Hz is at or beyond the Nyquist frequency {nyq} Hz of the "
                                              f"{rate_hz} Hz loop")
    if ls.damping_Ns_per_m is not None and not ls.damping_Ns_per_m > 0:
        raise _err(cfg, f"{base}.damping_Ns_per_m", f"must be > 0 (a negative skyhook gain destabilizes), "
                                                    f"got {ls.damping_Ns_per_m}")
    if not ls.leak_hz < ls.bandwidth_hz / 4:
        raise _err(cfg, f"{base}.leak_hz", f"must be below a quarter of bandwidth_hz ({ls.bandwidth_hz} Hz) so "
                                           f"the skyhook acts in the active band, got {ls.leak_hz}")
    if not ls.rolloff_hz > 2 * ls.bandwidth_hz:
        raise _err(cfg, f"{base}.rolloff_hz", f"must be above twice bandwidth_hz ({ls.bandwidth_hz} Hz), "
                                              f"got {ls.rolloff_hz}")
    if ls.discretization not in ("tustin", "zoh"):
        raise _err(cfg, f"{base}.discretization", f"must be tustin or zoh, got {ls.discretization!r}")
    if not ls.rolloff_damping > 0:
        raise _err(cfg, f"{base}.rolloff_damping", f"must be > 0, got {ls.rolloff_damping}")
    ob = specs.observer
    base = f"{KEY}.observer"
    if not (ob.observer_bandwidth_hz > 0 and ob.observer_bandwidth_hz < nyq / 2):
        raise _err(cfg, f"{base}.observer_bandwidth_hz", f"must be in (0, {nyq / 2}) Hz (a quarter of the loop "
                                                         f"rate), got {ob.observer_bandwidth_hz}")
    if not 0 < ob.observer_damping <= 1:
        raise _err(cfg, f"{base}.observer_damping", f"must be in (0, 1], got {ob.observer_damping}")
    if not ob.controller_pole_ratio > 1:
        raise _err(cfg, f"{base}.controller_pole_ratio", f"must be > 1 (the observer must be faster than the "
                                                         f"state feedback), got {ob.controller_pole_ratio}")
    if ob.observer_poles_z is not None:
        p = np.asarray(ob.observer_poles_z)
        for i, z in enumerate(p):
            if not abs(z) < 1:
                key = f"{base}.observer_poles_z_re"
                raise _err(cfg, key, f"pole {i} = {z:.4g} has |z| = {abs(z):.4g} >= 1: a discrete pole on or "
                                     f"outside the unit circle is unstable")
        for i, z in enumerate(p):
            mult = int(np.sum(np.abs(p - z) < 1e-9))
            if mult > 3:
                raise _err(cfg, f"{base}.observer_poles_z_re", f"pole {i} = {z:.4g} is repeated {mult} times; "
                                                               f"multiplicity may not exceed rank C = 3 (seed 6.3.3)")
        if not _conjugate_closed(p):
            raise _err(cfg, f"{base}.observer_poles_z_im", "complex poles must come in conjugate pairs")
    lq = specs.lqg
    base = f"{KEY}.lqg"
    for name in ("displacement_scale_m", "velocity_scale_m_per_s", "force_scale_N", "floor_corner_hz",
                 "floor_accel_noise_m_per_s2", "force_noise_N"):
        v = getattr(lq, name)
        if not (np.isfinite(v) and v > 0):
            raise _err(cfg, f"{base}.{name}", f"must be > 0, got {v}")
    if lq.floor_corner_hz >= nyq / 10:
        raise _err(cfg, f"{base}.floor_corner_hz", f"must be well below Nyquist ({nyq} Hz), got {lq.floor_corner_hz}")
    if not specs.sensor_noise_m_per_s2_rms > 0:
        raise _err(cfg, "sensors.noise_m_per_s2_rms", "must be > 0 for the Kalman filter")
    return specs


def _conjugate_closed(p: np.ndarray) -> bool:
    remaining = list(p)
    while remaining:
        z = remaining.pop(0)
        if abs(z.imag) < 1e-12:
            continue
        j = int(np.argmin([abs(w - np.conj(z)) for w in remaining])) if remaining else -1
        if j < 0 or abs(remaining[j] - np.conj(z)) > 1e-9 * max(1.0, abs(z)):
            return False
        remaining.pop(j)
    return True
