"""The ``controllers`` section of a payload file: a schema whose subsections are registered.

Config may not import the controllers (they import config), so the section's subsections are
not listed here: each controller design (avis.controllers.designs.<name>) and each chained stage
of a mode (the floor feedforward) declares the schema of its own subsection next to its code
and registers it with :func:`register_section` when it is imported. The section is
``deferred`` (avis.config.schema.Section): a payload file read before the controllers were
imported keeps the subsections it could not check yet, and :func:`controllers_values` checks
them (with the file, line and key in every error) where the designs are known. Every key is
optional with a default, so a payload file need only state what differs. Checks that need the
loop rate or several keys at once (bandwidth below Nyquist, poles inside the unit circle, ...)
are the designs' own (avis.controllers.spec), which name the key in their error.
"""
from __future__ import annotations

from typing import Any

from avis.config.schema import Field, Section, complete

#: subsection name -> its schema, filled by :func:`register_section`.
_SECTIONS: dict[str, Field | Section] = {}
#: Set by :func:`sections_complete` once the controllers have registered every built-in section.
_complete = [False]

#: The payload schema's ``controllers`` section (avis.config.payload); its fields are the live
#: registry above, so a subsection registered later is known to every later read. Until the
#: controllers are imported a subsection the registry lacks is deferred; afterwards it is an
#: unknown key, as any other.
CONTROLLERS = Section(_SECTIONS, doc="controller design specifications", required=False,
                      deferred=lambda: not _complete[0])


def sections_complete() -> None:
    """Say that every built-in subsection is registered (avis.controllers, on import): from now on
    a payload file's unknown subsection is refused when the file is read."""
    _complete[0] = True


def opt(kind: str, doc: str, default: object, **bounds: object) -> Field:
    """An optional field with its default (every key of the controllers section is optional).

    Parameters
    ----------
    kind : str
        Field kind (avis.config.schema.Field).
    doc : str
        What the key is, with its unit.
    default : object
        Value when the file does not state the key.
    **bounds
        ``gt``, ``ge``, ``lt``, ``le``, ``choices``, ``length``, ``nullable`` of :class:`Field`.

    Returns
    -------
    Field
    """
    return Field(kind, doc, required=False, default=default, **bounds)  # type: ignore[arg-type]


def register_section(name: str, schema: Section) -> None:
    """Register the schema of subsection ``controllers.<name>`` (at import of its module).

    Parameters
    ----------
    name : str
        The subsection's key under ``controllers:``.
    schema : Section
        Its schema; registering the same object again is a no-op.

    Raises
    ------
    ValueError
        When another schema is registered under ``name``.
    """
    if _SECTIONS.get(name, schema) is not schema:
        raise ValueError(f"controllers.{name}: a different schema is registered under this name")
    _SECTIONS[name] = schema


def unregister_section(name: str) -> None:
    """Forget subsection ``controllers.<name>`` (a design a test registered for itself)."""
    _SECTIONS.pop(name, None)


def default_of(schema: Section, key: str) -> Any:
    """The default of field ``key`` of a section's schema (the one source of the defaults).

    Parameters
    ----------
    schema : Section
        A subsection's schema.
    key : str
        One of its fields.

    Returns
    -------
    object
        The field's default value.
    """
    field = schema.fields[key]
    assert isinstance(field, Field)
    return field.default


def controllers_values(cfg: Any) -> dict[str, Any]:
    """The ``controllers`` section of a validated payload, every registered subsection checked.

    Parameters
    ----------
    cfg : PayloadConfig
        The payload (its ``values``, ``lines`` and ``path``).

    Returns
    -------
    dict
        Subsection name -> its values, defaults filled in; also stored back into
        ``cfg.values["controllers"]`` (checking is done once).

    Raises
    ------
    ConfigError
        For an unknown subsection or a bad value in one that could not be checked when the file
        was read (naming file, line and key).
    """
    values = complete(cfg.values.get("controllers") or {}, CONTROLLERS, cfg.path, cfg.lines, "controllers")
    cfg.values["controllers"] = values
    return values
