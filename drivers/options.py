"""Driver options from text: ``key=value`` pairs checked against a frozen settings dataclass.

The daemon and the command line hand drivers their options as strings
(``--driver-option interface=slcan``); tests and code pass typed values. Both go through
:func:`settings_from_options`, which converts each value to the field's declared type and
names the option and the driver in every error, so a typo never silently becomes a default.
"""
from __future__ import annotations

import dataclasses
import typing
from typing import Any, Mapping, TypeVar

from avis.drivers.base import DriverInitializationError

S = TypeVar("S")

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def _convert(driver: str, key: str, kind: Any, value: Any) -> Any:
    """Convert one option value to ``kind`` (a type or ``X | None``)."""
    args = typing.get_args(kind)
    if type(None) in args:  # Optional[...]
        if value is None or (isinstance(value, str) and value.strip().lower() in ("", "none", "null")):
            return None
        kind = next(a for a in args if a is not type(None))
    where = f"{driver}: option {key!r}"
    if kind is bool:
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in _TRUE:
            return True
        if text in _FALSE:
            return False
        raise DriverInitializationError(f"{where} must be true or false, got {value!r}")
    if kind is int:
        if isinstance(value, bool):
            raise DriverInitializationError(f"{where} must be an integer, got {value!r}")
        try:
            return int(value, 0) if isinstance(value, str) else int(value)
        except (TypeError, ValueError):
            raise DriverInitializationError(f"{where} must be an integer, got {value!r}") from None
    if kind is float:
        try:
            out = float(value)
        except (TypeError, ValueError):
            raise DriverInitializationError(f"{where} must be a number, got {value!r}") from None
        if out != out or out in (float("inf"), float("-inf")):
            raise DriverInitializationError(f"{where} must be finite, got {value!r}")
        return out
    if kind is str:
        if not isinstance(value, str):
            raise DriverInitializationError(f"{where} must be text, got {value!r}")
        return value
    raise TypeError(f"{where}: unsupported option type {kind!r}")  # pragma: no cover - settings bug


def settings_from_options(cls: type[S], options: Mapping[str, Any] | S | None, driver: str) -> S:
    """Build ``cls`` (a frozen dataclass) from a mapping of option names to values.

    Parameters
    ----------
    cls : type
        The settings dataclass; its field annotations give the types (bool, int, float, str,
        or ``X | None``).
    options : mapping, instance of cls, or None
        Values as text or typed; an instance is returned unchanged, None gives the defaults.
    driver : str
        Driver name for error messages.

    Raises
    ------
    DriverInitializationError
        For an unknown option (listing the known ones) or a value of the wrong type.
    """
    if options is None:
        return cls()
    if isinstance(options, cls):
        return options
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    values: dict[str, Any] = {}
    for key, value in dict(typing.cast(Mapping[str, Any], options)).items():
        if key not in hints:
            raise DriverInitializationError(f"{driver}: unknown option {key!r} (known: {', '.join(names)})")
        values[key] = _convert(driver, key, hints[key], value)
    try:
        return cls(**values)
    except ValueError as exc:  # __post_init__ range checks
        raise DriverInitializationError(f"{driver}: {exc}") from None


def parse_option_text(text: str) -> dict[str, str]:
    """``"a=1,b=x"`` -> ``{"a": "1", "b": "x"}``; empty text gives an empty mapping."""
    out: dict[str, str] = {}
    for item in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise DriverInitializationError(f"driver option {item!r} is not key=value")
        out[key.strip()] = value.strip()
    return out
