"""Design specifications read from a payload's ``controllers`` section, checked against the rate.

Each design's section is declared by its module (avis.controllers.designs.<name>): the schema
checks each key alone when the file is read; here every registered design reads its spec from
its section and checks what needs the loop rate or several keys together, and each refusal is a
:class:`DesignError` naming the key (and, through the payload file, its line).
"""
from __future__ import annotations

from typing import Any, Mapping

from avis.config.schema_controllers import controllers_values

from avis.controllers import registry
from avis.controllers.designs.loop_shaping import AUTO_ROLLOFF_HZ, TUNED_KEYS, LoopShapingSpec
from avis.controllers.designs.lqg import LQG_TUNED_KEYS, LqgSpec
from avis.controllers.designs.pole_placement import ObserverSpec
from avis.controllers.registry import KEY, DesignError, config_error

__all__ = ["AUTO_ROLLOFF_HZ", "KEY", "LQG_TUNED_KEYS", "TUNED_KEYS", "ControllerSpecs", "DesignError",
           "LoopShapingSpec", "LqgSpec", "ObserverSpec", "check_specs", "specs_from_config"]

#: Sensor noise when the payload states none [m/s^2 rms].
DEFAULT_SENSOR_NOISE_M_PER_S2_RMS = 1.0e-4


class ControllerSpecs:
    """The spec of every registered design (by its payload section) plus the sensor noise.

    ``specs.loop_shaping`` is the spec of section ``loop_shaping``; sections not given are the
    design's defaults (``spec_type()``). Immutable: :meth:`replace` returns a changed copy.

    Parameters
    ----------
    sensor_noise_m_per_s2_rms : float
        The accelerometers' noise [m/s^2 rms].
    **sections
        Section name -> spec.
    """

    __slots__ = ("_sections", "sensor_noise_m_per_s2_rms")

    def __init__(self, sensor_noise_m_per_s2_rms: float = DEFAULT_SENSOR_NOISE_M_PER_S2_RMS, **sections: Any) -> None:
        known = {e.section: e for e in registry.designs()}
        unknown = set(sections) - set(known)
        if unknown:
            raise TypeError(f"no design has section {', '.join(sorted(unknown))}; known: {', '.join(known)}")
        specs = {s: sections[s] if s in sections else e.spec_type() for s, e in known.items()}
        object.__setattr__(self, "_sections", specs)
        object.__setattr__(self, "sensor_noise_m_per_s2_rms", sensor_noise_m_per_s2_rms)

    @property
    def sections(self) -> Mapping[str, Any]:
        """Section name -> spec, in the designs' order."""
        return dict(self._sections)

    def __getattr__(self, name: str) -> Any:
        try:
            return object.__getattribute__(self, "_sections")[name]
        except KeyError:
            raise AttributeError(name) from None

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("ControllerSpecs is immutable; use replace()")

    def replace(self, **changes: Any) -> "ControllerSpecs":
        """A copy with some sections' specs (or ``sensor_noise_m_per_s2_rms``) changed.

        Parameters
        ----------
        **changes
            Section name -> its new spec (``loop_shaping=LoopShapingSpec(...)``), or
            ``sensor_noise_m_per_s2_rms`` -> the accelerometers' noise [m/s^2 rms].

        Returns
        -------
        ControllerSpecs
        """
        noise = changes.pop("sensor_noise_m_per_s2_rms", self.sensor_noise_m_per_s2_rms)
        return ControllerSpecs(noise, **{**self._sections, **changes})

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ControllerSpecs) and self._sections == other._sections \
            and self.sensor_noise_m_per_s2_rms == other.sensor_noise_m_per_s2_rms

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}={v!r}" for k, v in self._sections.items())
        return f"ControllerSpecs({inner}, sensor_noise_m_per_s2_rms={self.sensor_noise_m_per_s2_rms!r})"


def specs_from_config(cfg: Any, rate_hz: float) -> ControllerSpecs:
    """Read and check the ``controllers`` section of a :class:`avis.config.PayloadConfig`.

    Parameters
    ----------
    cfg : PayloadConfig
        The payload.
    rate_hz : float
        Loop rate [Hz].

    Returns
    -------
    ControllerSpecs
        Every registered design's spec, checked.

    Raises
    ------
    DesignError
        Naming the key, for specs that cannot work at ``rate_hz`` (a corner beyond Nyquist,
        a discrete pole on or outside the unit circle, ...).
    ConfigError
        For a subsection the file could not be checked against when it was read.
    """
    import numpy as np

    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise DesignError(f"loop rate must be a positive number of Hz, got {rate_hz}", "runtime.rate_hz")
    c = controllers_values(cfg)
    sensors = cfg.section("sensors") if "sensors" in cfg.values else {}
    noise = float(sensors.get("noise_m_per_s2_rms", DEFAULT_SENSOR_NOISE_M_PER_S2_RMS)
                  or DEFAULT_SENSOR_NOISE_M_PER_S2_RMS)
    specs = {e.section: e.spec_from(c[e.section], cfg, rate_hz) for e in registry.designs()}
    return check_specs(ControllerSpecs(noise, **specs), rate_hz, cfg)


def check_specs(specs: ControllerSpecs, rate_hz: float, cfg: Any = None) -> ControllerSpecs:
    """Check specs against the loop rate; returns them (resolved) or raises :class:`DesignError`.

    Parameters
    ----------
    specs : ControllerSpecs
    rate_hz : float
        Loop rate [Hz].
    cfg : PayloadConfig, optional
        For the ``file:line`` of a refused key.
    """
    checked = {e.section: e.checked(getattr(specs, e.section), rate_hz, cfg) for e in registry.designs()}
    if not specs.sensor_noise_m_per_s2_rms > 0:
        raise config_error(cfg, "sensors.noise_m_per_s2_rms", "must be > 0 for the Kalman filter")
    return ControllerSpecs(specs.sensor_noise_m_per_s2_rms, **checked)
