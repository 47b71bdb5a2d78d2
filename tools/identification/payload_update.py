"""An identified model written back into its payload file, checked before it is written.

The text is rewritten by :mod:`avis.config.rewrite` (comments and layout kept); the new file is
parsed and validated again, and every updated parameter read back from it, before anything is
written: a payload file that would not load, or would load other values than the fit found, is
never written.
"""
from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Any

import numpy as np

from avis.atomic import write_text_atomic
from avis.config import ConfigError, PayloadConfig, parse_payload
from avis.config.rewrite import format_value, updated_payload_text
from avis.tools.identification.updating import get_parameter

#: Updating parameter -> dotted key of the payload file that holds it.
CONFIG_KEYS = {
    "k": "springs.stiffness_N_per_m",
    "ka": "actuators.stiffness_N_per_m",
    "Da": "actuators.damping_Ns_per_m",
    "m": "mass.mass_kg",
    "Jxx": "mass.inertia_xx_kgm2",
    "Jyy": "mass.inertia_yy_kgm2",
    "com_x": "mass.com_x_m",
    "com_y": "mass.com_y_m",
}


def config_changes(cfg: PayloadConfig, result: Any) -> dict[str, float]:
    """Dotted keys and values for the updated parameters.

    Parameters
    ----------
    cfg : PayloadConfig
        The payload the fit started from.
    result : UpdateResult
        The model updating's result (``names``, ``values``, ``values0``; SI units).

    Returns
    -------
    dict
        Dotted key -> new value. ``k`` scales the spring law: k(F) = k0 + slope ln(F / F_ref)
        (seed section 4.2), so both k0 and the slope are scaled to scale k at every load alike.
    """
    changes: dict[str, float] = {}
    for name in result.names:
        key = CONFIG_KEYS[name]
        if name == "k":
            factor = result.values["k"] / result.values0["k"]
            s = cfg.section("springs")
            changes[key] = s["stiffness_N_per_m"] * factor
            if s.get("slope_N_per_m"):
                changes["springs.slope_N_per_m"] = s["slope_N_per_m"] * factor
        else:
            changes[key] = result.values[name]
    return changes


def write_updated_config(cfg: PayloadConfig, result: Any, out: str | Path, source: str) -> Path:
    """Write the updated payload file, refusing one that would not load as the fit says.

    Parameters
    ----------
    cfg : PayloadConfig
        The payload the fit started from (its file is rewritten, comments kept).
    result : UpdateResult
        The model updating's result, with standard deviations (``std``).
    out : str or Path
        Where to write; written atomically (the old file or the new one, never half of one).
    source : str
        What the values were identified from (the recording), for the file's top comment.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    ConfigError
        The updated text would not load, or loads other values than the fit found.
    """
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    note = (f"Updated by avis identify from {source} on {stamp}: "
            + ", ".join(f"{n} = {format_value(result.values[n])} +/- {result.std[n]:.2g}" for n in result.names))
    text = updated_payload_text(cfg, config_changes(cfg, result), note)
    try:
        check = parse_payload(text, str(out))
    except ConfigError as exc:
        raise ConfigError(f"the updated configuration would not load: {exc}") from None
    for name in result.names:
        got, want = get_parameter(check.table, name), result.values[name]
        if not np.isclose(got, want, rtol=1e-4, atol=1e-9):
            raise ConfigError(f"the updated configuration gives {name} = {got}, expected {want}")
    return write_text_atomic(out, text)
