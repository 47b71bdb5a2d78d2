"""The control socket's argument rules, in one home for both ends: the daemon validates every
request with them (avis.runtime.service.protocol) and :class:`avis.Client` checks its arguments
with the same functions before sending, so a script learns of a bad value where it wrote it, with
the same message the daemon would give. Standard library only (the client imports it).

What needs the daemon itself (the excitation kinds' signal checks, the payload's force limit)
stays with the daemon.
"""
from __future__ import annotations

import json
import math
import re
from typing import Any

from avis.errors import InputError

__all__ = ["EXCITATION_START_ARGS", "RequestError", "channels_arg", "excitation_start_args", "int_arg", "num_arg",
           "str_arg"]


class RequestError(InputError, ValueError):
    """A request that is not acceptable; the message says which part and why."""


_CONTROL = re.compile(r"[\x00-\x1f\x7f]")

#: Arguments of ``excitation start`` (besides ``action``).
EXCITATION_START_ARGS = frozenset({"kind", "channels", "level_N", "f_lo_hz", "f_hi_hz", "duration_s", "period_s",
                                   "seed", "identify", "periods_per_block", "saturate"})


def str_arg(v: Any, key: str, choices: tuple[str, ...] | None = None) -> str:
    """A non-empty string without control characters (one of ``choices`` when given).

    Parameters
    ----------
    v : object
        The value as received.
    key : str
        Its name in the request, for the message.
    choices : tuple of str, optional
        The values allowed.

    Returns
    -------
    str
        ``v``.
    """
    if not isinstance(v, str) or not v:
        raise RequestError(f"'{key}' must be a non-empty string, got {json.dumps(v)}")
    if choices is not None and v not in choices:
        raise RequestError(f"'{key}' must be one of {', '.join(choices)}, got {json.dumps(v)}")
    if _CONTROL.search(v):
        # A NUL in a path is a ValueError deep in the file system calls; a newline in a name
        # forges a log line: neither reaches the daemon.
        raise RequestError(f"'{key}' must not contain control characters (NUL, newline, ...), got {json.dumps(v)}")
    return v


def num_arg(v: Any, key: str, lo: float | None = None, hi: float | None = None, positive: bool = False) -> float:
    """A finite number (not a bool) within the bounds given.

    Parameters
    ----------
    v : object
        The value as received.
    key : str
        Its name in the request.
    lo, hi : float, optional
        Inclusive bounds.
    positive : bool
        Whether it must be > 0.

    Returns
    -------
    float
        ``v`` as a float.
    """
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise RequestError(f"'{key}' must be a finite number, got {json.dumps(v)}")
    v = float(v)
    if positive and not v > 0:
        raise RequestError(f"'{key}' must be > 0, got {v:g}")
    if lo is not None and v < lo:
        raise RequestError(f"'{key}' must be >= {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise RequestError(f"'{key}' must be <= {hi:g}, got {v:g}")
    return v


def int_arg(v: Any, key: str, lo: int, hi: int) -> int:
    """An integer (not a bool) in ``[lo, hi]``.

    Parameters
    ----------
    v : object
        The value as received.
    key : str
        Its name in the request.
    lo, hi : int
        Inclusive bounds.

    Returns
    -------
    int
        ``v``.
    """
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise RequestError(f"'{key}' must be an integer in [{lo}, {hi}], got {json.dumps(v)}")
    return v


def channels_arg(v: Any) -> tuple[int, ...]:
    """A list of 1 to 4 distinct actuator numbers 1..4.

    Parameters
    ----------
    v : object
        The value as received.

    Returns
    -------
    tuple of int
        The channels in the order given.
    """
    if not isinstance(v, list) or not v or len(v) > 4:
        raise RequestError(f"'channels' must be a list of 1 to 4 actuator numbers, got {json.dumps(v)}")
    out = tuple(int_arg(c, "channels[]", 1, 4) for c in v)
    if len(set(out)) != len(out):
        raise RequestError(f"'channels' lists an actuator twice: {list(out)}")
    return out


def excitation_start_args(a: dict[str, Any], kinds: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Check the arguments of ``excitation start`` (without ``action``).

    Parameters
    ----------
    a : dict
        The arguments as received.
    kinds : tuple of str, optional
        The excitation kinds the daemon plays (the daemon passes them; the client leaves the
        check to the daemon).

    Returns
    -------
    dict
        The keyword arguments of the daemon's excitation spec, typed (``saturate`` included
        when given).
    """
    extra = set(a) - EXCITATION_START_ARGS
    if extra:
        raise RequestError(f"unknown excitation argument(s) {', '.join(sorted(extra))}; "
                           f"known: {', '.join(sorted(EXCITATION_START_ARGS))}")
    for req in ("kind", "channels", "level_N"):
        if req not in a:
            raise RequestError(f"excitation start needs '{req}'")
    kw: dict[str, Any] = {
        "kind": str_arg(a["kind"], "kind", kinds),
        "channels": channels_arg(a["channels"]),
        "level_N": num_arg(a["level_N"], "level_N", hi=1e3, positive=True),
    }
    for key in ("f_lo_hz", "f_hi_hz", "period_s"):
        if key in a:
            kw[key] = num_arg(a[key], key, hi=1e6, positive=True)
    if "duration_s" in a and a["duration_s"] is not None:
        kw["duration_s"] = num_arg(a["duration_s"], "duration_s", hi=1e6, positive=True)
    if "seed" in a:
        kw["seed"] = int_arg(a["seed"], "seed", 0, 2**32 - 1)
    if "periods_per_block" in a:
        kw["periods_per_block"] = int_arg(a["periods_per_block"], "periods_per_block", 1, 1000)
    for flag in ("identify", "saturate"):
        if flag in a:
            if not isinstance(a[flag], bool):
                raise RequestError(f"'{flag}' must be true or false, got {json.dumps(a[flag])}")
            kw[flag] = a[flag]
    if "period_s" in kw and kw["period_s"] > 600:
        raise RequestError(f"'period_s' must be <= 600 s, got {kw['period_s']:g}")
    return kw
