"""Operating modes: a feedback design, optionally with one chained stage, composed from registries.

A mode is ``passive`` (no controller), a registered design alone (avis.controllers.registry:
the mode has the design's name), or a design followed by a chained stage kind registered here
(``X+ff``: the model floor feedforward; ``loop_shaping+fxlms``: the adaptive one). Each stage
kind is declared once, in its module of avis.runtime.stages (discovered with pkgutil): the
suffix of its modes, the feedback designs it composes with, how a payload's bundle builds it and
the loop stage that runs it. :data:`ALL_MODES` and the other tables are live views of the
registries (a design or stage kind registered later is a mode at once), never literals.

``observer`` / ``observer+ff`` are accepted as aliases of ``lqg`` / ``lqg+ff`` (:data:`MODE_ALIASES`):
what the name meant before modes and designs shared names. They are aliases only: no registry
declares them, and the payload section ``controllers.observer`` (pole placement's) is unrelated.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterator, Mapping, Sequence

from avis.controllers import registry as designs

PASSIVE = "passive"


@dataclass(frozen=True)
class StageKind:
    """A stage a mode may chain after its feedback design (one declaration per kind).

    Attributes
    ----------
    suffix : str
        The modes are ``<design>+<suffix>``.
    kind : str
        Its key in :attr:`ControllerBundle.feedforward` (``model``, ``fxlms``).
    what : str
        Its name in messages (``floor feedforward``).
    build : callable
        ``build(cfg, rate_hz, controllers, built) -> object or None``: the stage's step object
        for a payload, from the bundle's feedback controllers (mode -> step object) and the
        stages built before it (kind -> object); None: not available, without an error.
        Raises for a payload it cannot be built for (the modes then say why).
    feedback : tuple of str, optional
        The designs it composes with; None: every registered design.
    needs : tuple of str
        Kinds that must have been built first (a failure of one makes these modes unavailable).
    adaptive : bool
        Learns its force online from zero (a switch into it needs the other feedforward faded out).
    order : int
        Position in the mode listing.
    """

    suffix: str
    kind: str
    what: str
    build: Callable[[Any, float, dict[str, Any], dict[str, Any]], Any]
    feedback: tuple[str, ...] | None = None
    needs: tuple[str, ...] = ()
    adaptive: bool = False
    order: int = 100

    def composes_with(self, design: str) -> bool:
        """True when ``design`` runs with this stage (``design+suffix`` is a mode)."""
        return self.feedback is None or design in self.feedback


_STAGES: dict[str, StageKind] = {}
_discovered = False


def register_stage(stage: StageKind) -> StageKind:
    """Register a stage kind (at import of its module); returns it.

    Raises
    ------
    ValueError
        When another stage kind has that suffix or kind.
    """
    for s in _STAGES.values():
        if s is not stage and (s.suffix == stage.suffix or s.kind == stage.kind):
            raise ValueError(f"a stage kind +{s.suffix} ({s.kind}) is registered already")
    _STAGES[stage.suffix] = stage
    return stage


def unregister_stage(suffix: str) -> None:
    """Forget the stage kind of modes ``*+suffix``."""
    _STAGES.pop(suffix, None)


def stage_kinds() -> tuple[StageKind, ...]:
    """Every registered stage kind, in order."""
    global _discovered
    if not _discovered:
        _discovered = True
        import avis.runtime.stages  # noqa: F401  (each module there registers itself)
    return tuple(sorted(_STAGES.values(), key=lambda s: s.order))


@dataclass(frozen=True)
class Mode:
    """One operating mode.

    Attributes
    ----------
    name : str
    design : str or None
        The feedback design it runs (None: passive).
    stage : StageKind or None
        The chained stage (None: feedback alone).
    """

    name: str
    design: str | None
    stage: StageKind | None = None

    @property
    def feedback_mode(self) -> str:
        """The mode of its feedback alone (what a ``+ff`` mode falls back to)."""
        return self.design if self.design is not None else PASSIVE


def modes() -> dict[str, Mode]:
    """Every mode a client may select, in order: passive, each design, each design + stage."""
    names = designs.names()
    out = {PASSIVE: Mode(PASSIVE, None)}
    out.update({n: Mode(n, n) for n in names})
    for s in stage_kinds():
        out.update({f"{n}+{s.suffix}": Mode(f"{n}+{s.suffix}", n, s) for n in names if s.composes_with(n)})
    return out


def mode(name: str) -> Mode | None:
    """The mode ``name`` (None for a name that is none)."""
    return modes().get(name)


class _LiveMapping(Mapping[str, Any]):
    """A read-only mapping computed from the registries at each use."""

    def __init__(self, build: Callable[[], dict[str, Any]]) -> None:
        self._build = build

    def __getitem__(self, key: str) -> Any:
        return self._build()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._build())

    def __len__(self) -> int:
        return len(self._build())

    def __repr__(self) -> str:
        return repr(self._build())


class _LiveNames(Sequence[str]):
    """A read-only tuple of names computed from the registries at each use."""

    def __init__(self, build: Callable[[], tuple[str, ...]]) -> None:
        self._build = build

    def __getitem__(self, i: Any) -> Any:
        return self._build()[i]

    def __len__(self) -> int:
        return len(self._build())

    def __contains__(self, x: object) -> bool:
        return x in self._build()

    def __iter__(self) -> Iterator[str]:
        return iter(self._build())

    def __repr__(self) -> str:
        return repr(self._build())


#: mode -> design name, passive and the designs alone (None: no controller).
MODES: Mapping[str, str | None] = _LiveMapping(lambda: {k: m.design for k, m in modes().items() if m.stage is None})
#: Feedforward mode -> (the feedback mode it runs with, the stage's kind).
FEEDFORWARD_MODES: Mapping[str, tuple[str, str]] = _LiveMapping(
    lambda: {k: (m.feedback_mode, m.stage.kind) for k, m in modes().items() if m.stage is not None})
#: Every mode a client may select -> the feedback design it runs (None: passive).
ALL_MODES: Mapping[str, str | None] = _LiveMapping(lambda: {k: m.design for k, m in modes().items()})
#: The modes that run a controller.
ACTIVE_MODES: Sequence[str] = _LiveNames(lambda: tuple(k for k, m in modes().items() if m.design is not None))
#: The designs alone.
FEEDBACK_MODES: Sequence[str] = _LiveNames(lambda: tuple(k for k, m in modes().items()
                                                         if m.design is not None and m.stage is None))
#: Other names a client may ask for -> the mode they select (compatibility aliases, see above).
MODE_ALIASES: dict[str, str] = {"observer": "lqg", "observer+ff": "lqg+ff"}
