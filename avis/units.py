"""Recorded units to SI: what the sidecar's ``units`` and ``calibration`` keys mean for a column.

Recordings from other acquisition chains come in volts, in g, in millinewtons. The interchange
format (recording-format.md) says so in the sidecar::

    units: {u1: V, y1: g}                 # the unit of the value in the file, per column
    calibration: {u1: 12.5}               # physical (SI) value = factor x recorded value

The identification and the diagnosis work in the SI units of the seed's model (N, m/s^2, m). This
module turns the two keys into one factor per column, and refuses what it cannot convert rather
than guess: a column in volts without a calibration factor would otherwise be read as newtons,
and every gain, mass and stiffness fitted from it would be wrong by the unknown sensitivity.

``calibration_applied`` (written by ``avis import``) records a scale already in the values; it
is never applied again.
"""
from __future__ import annotations

import math
from dataclasses import replace
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from avis.errors import LocatedError

#: SI unit of each kind of column, by its prefix (recording-format.md's column table).
SI_UNITS: dict[str, str] = {"u": "N", "e": "N", "y": "m/s^2", "b": "m/s^2", "x": "m"}

_G = 9.80665  # standard gravity [m/s^2] (ISO 80000-3), the accelerometer datasheets' "g"

#: Unit spellings that convert without a calibration factor: unit -> (SI unit, factor to SI).
_CONVERTIBLE: dict[str, tuple[str, float]] = {
    "N": ("N", 1.0), "mN": ("N", 1e-3), "kN": ("N", 1e3),
    "m/s^2": ("m/s^2", 1.0), "m/s2": ("m/s^2", 1.0), "m/s**2": ("m/s^2", 1.0), "m s^-2": ("m/s^2", 1.0),
    "m/s²": ("m/s^2", 1.0), "mm/s^2": ("m/s^2", 1e-3), "mm/s2": ("m/s^2", 1e-3), "mm/s²": ("m/s^2", 1e-3),
    "g": ("m/s^2", _G), "mg": ("m/s^2", _G * 1e-3), "ug": ("m/s^2", _G * 1e-6), "µg": ("m/s^2", _G * 1e-6),
    "m": ("m", 1.0), "mm": ("m", 1e-3), "um": ("m", 1e-6), "µm": ("m", 1e-6), "nm": ("m", 1e-9),
}


class UnitsError(LocatedError):
    """A sidecar's ``units`` or ``calibration`` cannot be turned into SI for a column."""

    def __init__(self, message: str, file: str, column: str | None = None):
        super().__init__(message, file, item_label="column" if column else "key", item=column)


def _kind(column: str) -> str | None:
    """The column's kind (its prefix) when it is one of the format's signals u1..x4, else None."""
    if len(column) >= 2 and column[0] in SI_UNITS and column[1:].isdigit():
        return column[0]
    return None


def _mapping(meta: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
    value = meta.get(key)
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise UnitsError(f"sidecar key '{key}' must map columns to values (e.g. {key}: {{y1: ...}}), "
                         f"got {type(value).__name__}", where)
    return dict(value)


def si_factors(meta: Mapping[str, Any], columns: Iterable[str], where: str) -> dict[str, float]:
    """Factor to SI for every signal column: SI value = factor x recorded value.

    Parameters
    ----------
    meta : mapping
        The sidecar.
    columns : iterable of str
        The recording's columns (``t`` and unknown columns get no factor).
    where : str
        The sidecar's path, for messages.

    Returns
    -------
    dict
        ``column -> factor`` for the format's signal columns (1.0 where nothing is stated).

    Raises
    ------
    UnitsError
        A unit that is not the column's kind (``y1: N``), a unit that needs a calibration factor
        the sidecar does not give (``y1: V``), or a factor that is not a finite non-zero number.
    """
    units = _mapping(meta, "units", where)
    cal = _mapping(meta, "calibration", where)
    applied = _mapping(meta, "calibration_applied", where)
    cols = list(columns)
    for key, table in (("units", units), ("calibration", cal)):
        for c in table:
            if c not in cols:
                raise UnitsError(f"sidecar key '{key}' names a column the recording does not have "
                                 f"(columns: {', '.join(cols)})", where, str(c))
    out: dict[str, float] = {}
    for c in cols:
        kind = _kind(c)
        if kind is None:
            continue
        si = SI_UNITS[kind]
        if c in cal:
            f = cal[c]
            if isinstance(f, bool) or not isinstance(f, (int, float)) or not math.isfinite(f) or f == 0:
                raise UnitsError(f"calibration factor must be a finite non-zero number ({si} per recorded unit), "
                                 f"got {f!r}", where, c)
            if c in applied:
                raise UnitsError("a calibration factor is given, and 'calibration_applied' says a scale is already "
                                 "in the values: remove one of the two", where, c)
            out[c] = float(f)
            continue
        unit = units.get(c)
        if unit is None:
            out[c] = 1.0
            continue
        if not isinstance(unit, str):
            raise UnitsError(f"unit must be text such as {si!r}, got {unit!r}", where, c)
        u = unit.strip()
        if u in _CONVERTIBLE:
            to, factor = _CONVERTIBLE[u]
            if to != si:
                raise UnitsError(f"recorded in {u!r}, which is not a unit of this column's quantity ({si})", where, c)
            out[c] = factor
            continue
        raise UnitsError(f"recorded in {u!r} and the sidecar gives no calibration factor for it: add "
                         f"'calibration: {{{c}: FACTOR}}' ({si} per {u}) to the sidecar; without it every gain, "
                         "mass and stiffness fitted from this column would be off by the unknown sensitivity", where, c)
    return out


def factor_row(meta: Mapping[str, Any], columns: Sequence[str], where: str) -> np.ndarray | None:
    """The factors as one row to multiply a block of samples by, None when every factor is 1."""
    f = si_factors(meta, columns, where)
    row = np.array([f.get(c, 1.0) for c in columns])
    return None if np.all(row == 1.0) else row


def stated_conversion(meta: Mapping[str, Any], columns: Sequence[str], where: str) -> dict[str, float]:
    """The factors that differ from 1 (for reports: what was converted, and by how much)."""
    return {c: f for c, f in si_factors(meta, columns, where).items() if f != 1.0}


def to_si(rec: Any) -> Any:
    """The recording with every signal column in SI (a new :class:`avis.recording.Recording`).

    The sidecar gains ``si_conversion`` (column -> factor applied) so that a report can say what
    was converted; a recording already in SI is returned as it is.
    """
    row = factor_row(rec.meta, rec.columns, str(rec.path))
    if row is None:
        return rec
    meta = dict(rec.meta)
    meta["si_conversion"] = {c: float(f) for c, f in zip(rec.columns, row) if f != 1.0}
    return replace(rec, data=rec.data * row, meta=meta)
