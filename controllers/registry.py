"""The registry of controller designs: one module per design registers everything of it here.

A design module (``avis.controllers.designs.<name>``, discovered with pkgutil, or any module
that calls :func:`register`, a test's for instance) declares one :class:`DesignEntry`: the
spec dataclass, the schema of its section under ``controllers:`` in the payload file, how a
validated section becomes a spec and how a spec is checked against the loop rate, the design
function, its acceptance checks, what it adds to the design report, its real-time step object
and its display label. :func:`avis.controllers.design.design_all`, the payload schema
(avis.config.schema_controllers), the runtime's modes (avis.runtime.bundle) and ``avis design``
iterate :func:`designs`; nothing outside the design's module names it.

    register(DesignEntry(name="zero", label="zero force", section="zero", schema=..., ...))
    [e.name for e in designs()]          # ['loop_shaping', 'pole_placement', 'lqg', 'zero']
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from avis.config.schema import Section
from avis.config.schema_controllers import register_section, sections_complete, unregister_section
from avis.errors import InputError
from avis.plant import TableParameters

from avis.controllers.checks import Check
from avis.controllers.sampled import LoopAnalysis
from avis.controllers.step import StepController

if TYPE_CHECKING:
    from avis.controllers.design import ControllerDesign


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


KEY = "controllers"


def config_error(cfg: Any, key: str, message: str) -> DesignError:
    """A :class:`DesignError` for dotted ``key`` of payload ``cfg`` (its ``file:line`` when known)."""
    where = cfg.where(key) if cfg is not None and hasattr(cfg, "where") else None
    return DesignError(message, key, where)


def tuned_elsewhere(section: dict, rate_hz: float) -> bool:
    """True when a section says it was tuned for a loop rate other than ``rate_hz`` [Hz]."""
    tuned = section.get("tuned_for_rate_hz")
    return tuned is not None and abs(float(tuned) - rate_hz) > 1e-9 * rate_hz


def tuned_note(what: str, tuned_for_rate_hz: float | None, rate_hz: float, hint: str = "") -> str | None:
    """The design note when a section's values were tuned for another loop rate, else None.

    Parameters
    ----------
    what : str
        What was tuned (``loop shaping``, ``LQG weights``).
    tuned_for_rate_hz : float or None
        The section's ``tuned_for_rate_hz`` [Hz].
    rate_hz : float
        The loop rate designed for [Hz].
    hint : str
        Appended (how to tune for this rate).
    """
    tuned = tuned_for_rate_hz
    if tuned is None or abs(tuned - rate_hz) <= 1e-9 * rate_hz:
        return None
    verb = "were" if what.endswith("s") else "was"
    return f"the payload's {what} {verb} tuned for {tuned:g} Hz; at {rate_hz:g} Hz the untuned defaults are used{hint}"


@dataclass(frozen=True)
class DesignContext:
    """What every design function is given besides its spec.

    Attributes
    ----------
    table : TableParameters
        The plant at the payload's working point.
    rate_hz : float
        Loop rate [Hz].
    sensor_mask : ndarray of bool, shape (4,)
        False for a lost accelerometer (the design must not read it).
    sensor_noise_m_per_s2_rms : float
        The accelerometers' noise [m/s^2 rms].
    """

    table: TableParameters
    rate_hz: float
    sensor_mask: np.ndarray
    sensor_noise_m_per_s2_rms: float


@dataclass(frozen=True)
class Realization:
    """A design's fused discrete state space (avis.controllers.step) and its own details.

    Attributes
    ----------
    A, B, C, D : ndarray
        Shapes (n, n), (n, 4), (4, n), (4, 4): accelerations [m/s^2] in, forces [N] out.
    B_w : ndarray, shape (n, 4)
        Anti-windup gain from (applied - commanded) force [N] into the state.
    details : object
        The design's own result (filter sections, poles, ...), kept on the ControllerDesign.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    B_w: np.ndarray
    details: Any = None


@dataclass(frozen=True)
class Adaptation:
    """How a design that fails a check is retried: one spec field scaled by factors in turn.

    Attributes
    ----------
    key : str
        The spec field varied.
    factors : tuple of float
        Tried in this order; the first design that passes every check is taken.
    enabled : callable
        ``enabled(spec) -> bool``: whether the spec asks for adaptation.
    feasible : callable
        ``feasible(spec, value, rate_hz) -> bool``: whether a scaled value is worth a design.
    """

    key: str
    factors: tuple[float, ...]
    enabled: Callable[[Any], bool]
    feasible: Callable[[Any, float, float], bool] = lambda spec, value, rate_hz: True


def fused_step(d: "ControllerDesign", force_limit_N: float | None) -> StepController:
    """The default real-time step object: the design's fused state space (avis.controllers.step).

    Parameters
    ----------
    d : ControllerDesign
        A design that passed its checks.
    force_limit_N : float or None
        Clip of the output [N] (the step object then runs its own anti-windup).

    Returns
    -------
    StepController
    """
    return StepController(d.name, d.rate_hz, d.A, d.B, d.C, d.D, d.B_w, d.sensor_mask, force_limit_N,
                          d.held_force_states)


@dataclass(frozen=True)
class DesignEntry:
    """Everything the system knows of one controller design (see the module docstring).

    Attributes
    ----------
    name : str
        Design name, also the name of the operating mode that runs it alone.
    label : str
        Display label (plots and tables of ``avis design``).
    section : str
        Its section under ``controllers:`` in the payload file.
    schema : Section
        That section's schema (every key optional with a default).
    spec_type : type
        The spec dataclass; ``spec_type()`` is the spec of an empty section.
    design : callable
        ``design(ctx: DesignContext, spec) -> Realization``; raises DesignError, ValueError or
        LinAlgError for a spec that cannot be realized.
    checks : callable
        ``checks(analysis) -> list of Check``: the acceptance checks beyond stability.
    read_spec : callable, optional
        ``read_spec(values, cfg, rate_hz) -> spec`` from the validated section; default
        ``spec_type(**values)``.
    check_spec : callable, optional
        ``check_spec(spec, rate_hz, cfg) -> spec``: the checks needing the rate or several keys
        (raise :class:`DesignError` naming the key); may return a resolved spec.
    adaptation : Adaptation, optional
        How a failing design is retried.
    report : callable, optional
        ``report(details) -> dict``: what the design adds to its entry of the design report.
    rate_note : callable, optional
        ``rate_note(spec, rate_hz) -> str or None``: a note on the design (tuned for another rate).
    held_force_states : callable, optional
        ``held_force_states(realization) -> slice or None``: the states that hold the applied
        force (a bumpless start sets them exactly; StepController).
    plant_checks : callable, optional
        ``plant_checks(ctx, realization) -> list of Check``: acceptance checks that need the plant
        (robust stability over pairs of perturbations, MIMO disk margins), after ``checks``.
    make_step : callable
        ``make_step(design, force_limit_N) -> StepControllerLike``; default :func:`fused_step`.
    order : int
        Position in listings and reports (the built-in designs: 10, 20, 30).
    """

    name: str
    label: str
    section: str
    schema: Section
    spec_type: type
    design: Callable[[DesignContext, Any], Realization]
    checks: Callable[[LoopAnalysis], list[Check]]
    read_spec: Callable[[dict, Any, float], Any] | None = None
    check_spec: Callable[[Any, float, Any], Any] | None = None
    adaptation: Adaptation | None = None
    report: Callable[[Any], dict] | None = None
    rate_note: Callable[[Any, float], "str | None"] | None = None
    held_force_states: Callable[[Realization], "slice | None"] | None = None
    plant_checks: Callable[[DesignContext, Realization], list[Check]] | None = None
    make_step: Callable[["ControllerDesign", "float | None"], Any] = fused_step
    order: int = 100
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    def spec_from(self, values: dict, cfg: Any, rate_hz: float) -> Any:
        """The spec of validated section ``values`` (see ``read_spec``).

        Parameters
        ----------
        values : dict
            The design's section under ``controllers:``, validated against :attr:`schema`
            (key -> value, the schema's defaults filled in).
        cfg : PayloadConfig or None
            The payload the section is from (for :func:`config_error`'s ``file:line``).
        rate_hz : float
            The loop rate designed for [Hz] (a section tuned for another rate may fall back to
            its defaults).

        Returns
        -------
        object
            An instance of :attr:`spec_type`.
        """
        if self.read_spec is not None:
            return self.read_spec(values, cfg, rate_hz)
        return self.spec_type(**values)

    def checked(self, spec: Any, rate_hz: float, cfg: Any = None) -> Any:
        """``spec`` checked against the loop rate (see ``check_spec``).

        Parameters
        ----------
        spec : object
            An instance of :attr:`spec_type` (from :meth:`spec_from`).
        rate_hz : float
            The loop rate designed for [Hz] (corners beyond Nyquist, discrete poles on or
            outside the unit circle are refused).
        cfg : PayloadConfig, optional
            The payload, so that a refusal names the key's ``file:line``.

        Returns
        -------
        object
            The spec, or the resolved spec ``check_spec`` returned.

        Raises
        ------
        DesignError
            Naming the key, for a spec that cannot work at ``rate_hz``.
        """
        return spec if self.check_spec is None else self.check_spec(spec, rate_hz, cfg)


_ENTRIES: dict[str, DesignEntry] = {}
_discovered = False


def register(entry: DesignEntry) -> DesignEntry:
    """Register a design (and the schema of its payload section); returns it.

    Called at import by each module of avis.controllers.designs (found by :func:`discover`),
    or by a test for a design of its own. Registering the same entry again is a no-op.

    Parameters
    ----------
    entry : DesignEntry
        The design; ``entry.schema`` becomes section ``controllers.<entry.section>`` of the
        payload schema.

    Returns
    -------
    DesignEntry
        ``entry`` (so a module can write ``ENTRY = register(DesignEntry(...))``).

    Raises
    ------
    ValueError
        When another design has that name or section.
    """
    old = _ENTRIES.get(entry.name)
    if old is not None and old is not entry:
        raise ValueError(f"a design named {entry.name!r} is registered already")
    if any(e.section == entry.section and e.name != entry.name for e in _ENTRIES.values()):
        raise ValueError(f"section controllers.{entry.section} belongs to another design")
    register_section(entry.section, entry.schema)
    _ENTRIES[entry.name] = entry
    return entry


def unregister(name: str) -> None:
    """Forget design ``name`` and its payload section (a design a test registered).

    Parameters
    ----------
    name : str
        The design's name; a name no design has is ignored.
    """
    entry = _ENTRIES.pop(name, None)
    if entry is not None:
        unregister_section(entry.section)


def discover() -> None:
    """Import every design module (avis.controllers.designs) and the feedforward's section once;
    the payload schema then knows every built-in ``controllers`` subsection."""
    global _discovered
    if not _discovered:
        _discovered = True
        import avis.controllers.designs  # noqa: F401  (each module there registers itself)
        import avis.controllers.feedforward  # noqa: F401  (registers controllers.feedforward)

        sections_complete()


def designs() -> tuple[DesignEntry, ...]:
    """Every registered design, in their ``order`` (then registration order)."""
    discover()
    return tuple(sorted(_ENTRIES.values(), key=lambda e: e.order))


def names() -> tuple[str, ...]:
    """The registered designs' names, in order."""
    return tuple(e.name for e in designs())


def entry(name: str) -> DesignEntry:
    """The registered design ``name``.

    Parameters
    ----------
    name : str
        Design name (``loop_shaping``, ``pole_placement``, ``lqg``, or one registered since).

    Returns
    -------
    DesignEntry

    Raises
    ------
    DesignError
        For a name no design has.
    """
    discover()
    try:
        return _ENTRIES[name]
    except KeyError:
        raise DesignError(f"no design named {name!r}; known: {', '.join(names())}") from None
