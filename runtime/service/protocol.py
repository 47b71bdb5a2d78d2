"""The control socket's protocol: one JSON object per line each way.

Request: ``{"cmd": NAME, ...arguments, "id": optional}``; reply: ``{"ok": true, ...}`` or
``{"ok": false, "error": "what was wrong"}``, echoing ``id``. Everything is validated here,
before anything reaches the loop: the line must be UTF-8 JSON, an object, with a known
``cmd``, only that command's arguments, each of the right type and range. A bad request gets
an error reply and changes nothing.

=================  ==========================================================================
cmd                arguments
=================  ==========================================================================
``status``         none
``mode``           ``mode``: passive | loop_shaping | pole_placement | lqg, each with ``+ff`` (floor feedforward) (``observer``: alias of lqg)
``payload``        ``path``: payload YAML to load, design, check and swap to (bumpless)
``reload``         none: the current payload file again (as SIGHUP)
``fault-reset``    none
``excitation``     ``action``: start | stop; for start: ``kind`` (random | multisine | sweep),
                   ``channels`` (list of 1..4), ``level_N``, optional ``f_lo_hz``, ``f_hi_hz``,
                   ``duration_s``, ``period_s``, ``seed``, ``periods_per_block``,
                   ``identify`` (default true: refused unless it can identify the 4 x 4 FRF),
                   ``saturate`` (default false: refused when the signal's peak exceeds the
                   payload's force limit; true only for a deliberate fault injection)
``recording``      ``action``: start | stop; for start optional ``dir``; for stop optional
                   ``prefix`` (stop only the recording started under that prefix: what a
                   start replied) or ``target`` (``recording``, the default: the ad-hoc
                   recording; ``archive``: the ``--record`` archive, only ever on purpose)
``shutdown``       none: ramp forces to zero and exit 0
=================  ==========================================================================
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from avis.runtime.bundle import ALL_MODES, MODE_ALIASES
from avis.runtime.excitation import KINDS, ExcitationSpec
from avis.request_rules import RequestError, excitation_start_args, str_arg

#: Longest request line [bytes]; the longest valid request (an excitation start with every
#: argument, or a payload path of PATH_MAX) is well under it.
MAX_LINE_BYTES = 8192
#: Longest number in a request, in characters: int() of a 5000-digit number is refused by
#: Python (and costs milliseconds of GIL before it is), a float64 needs at most 24.
MAX_NUMBER_CHARS = 40


#: A request that is not acceptable (the message says which part and why): the rules' error.
ProtocolError = RequestError


@dataclass(frozen=True)
class Request:
    """A validated request: the command, its arguments, the client's id."""

    cmd: str
    args: dict[str, Any] = field(default_factory=dict)
    id: Any = None


# The argument rules are avis/request_rules.py's, shared with avis.Client: one home, one message.
def _excitation(a: dict[str, Any]) -> dict[str, Any]:
    action = str_arg(a.pop("action", None), "action", ("start", "stop"))
    if action == "stop":
        if a:
            raise ProtocolError(f"excitation stop takes no arguments, got {', '.join(sorted(a))}")
        return {"action": "stop"}
    kw = excitation_start_args(a, KINDS)
    try:
        spec = ExcitationSpec(**kw)
    except ValueError as exc:
        raise ProtocolError(f"excitation: {exc}") from None
    return {"action": "start", "spec": spec}


def _recording(a: dict[str, Any]) -> dict[str, Any]:
    action = str_arg(a.pop("action", None), "action", ("start", "stop"))
    extra = set(a) - ({"dir"} if action == "start" else {"prefix", "target"})
    if extra:
        raise ProtocolError(f"unknown recording argument(s) {', '.join(sorted(extra))}")
    out: dict[str, Any] = {"action": action}
    if "dir" in a:
        out["dir"] = str_arg(a["dir"], "dir")
    if "prefix" in a:
        out["prefix"] = str_arg(a["prefix"], "prefix")
    if "target" in a:
        out["target"] = str_arg(a["target"], "target", ("recording", "archive"))
    if "prefix" in out and out.get("target") == "archive":
        raise ProtocolError("recording stop: give prefix or target=archive, not both")
    return out


def parse_request(line: bytes | str) -> Request:
    """Validate one request line.

    Raises
    ------
    ProtocolError
        For anything but a valid request, naming the problem.
    """
    if isinstance(line, bytes):
        if len(line) > MAX_LINE_BYTES:
            raise ProtocolError(f"request longer than {MAX_LINE_BYTES} bytes")
        try:
            line = line.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ProtocolError(f"request is not UTF-8 (byte {exc.start})") from None
    try:
        obj = json.loads(line, parse_int=_parse_int, parse_float=_parse_float, parse_constant=_parse_constant,
                         object_pairs_hook=_unique_keys)
    except (json.JSONDecodeError, RecursionError) as exc:
        msg = exc.msg if isinstance(exc, json.JSONDecodeError) else "nested too deeply"
        raise ProtocolError(f"malformed JSON: {msg}") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"a request must be a JSON object, got {type(obj).__name__}")
    rid = obj.pop("id", None)
    if rid is not None and (isinstance(rid, bool) or not isinstance(rid, (str, int))):
        raise ProtocolError("'id' must be a string or an integer")
    cmd = obj.pop("cmd", None)
    if not isinstance(cmd, str):
        raise ProtocolError(f"missing 'cmd' (one of {', '.join(COMMANDS)})")
    if cmd not in COMMANDS:
        raise ProtocolError(f"unknown command {json.dumps(cmd)}; known: {', '.join(COMMANDS)}")
    return Request(cmd, COMMANDS[cmd](obj), rid)


def _number_text(text: str) -> str:
    if len(text) > MAX_NUMBER_CHARS:
        raise ProtocolError(f"a number longer than {MAX_NUMBER_CHARS} characters")
    return text


def _parse_int(text: str) -> int:
    return int(_number_text(text))


def _parse_float(text: str) -> float:
    return float(_number_text(text))


def _parse_constant(text: str) -> float:
    raise ProtocolError(f"numbers must be finite JSON numbers, got {text}")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """An object whose keys are all different: ``{"cmd": "status", "cmd": "shutdown"}`` is
    refused, not read as its last key (the one a reader of the line may not notice)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ProtocolError(f"key {json.dumps(key)[:40]} appears twice")
        out[key] = value
    return out


def _none(a: dict[str, Any]) -> dict[str, Any]:
    if a:
        raise ProtocolError(f"takes no arguments, got {', '.join(sorted(map(str, a)))}")
    return {}


def _mode(a: dict[str, Any]) -> dict[str, Any]:
    mode = str_arg(a.pop("mode", None), "mode", tuple(ALL_MODES) + tuple(MODE_ALIASES))
    _none(a)
    return {"mode": MODE_ALIASES.get(mode, mode)}


def _payload(a: dict[str, Any]) -> dict[str, Any]:
    path = str_arg(a.pop("path", None), "path")
    _none(a)
    return {"path": path}


COMMANDS = {
    "status": _none,
    "mode": _mode,
    "payload": _payload,
    "reload": _none,
    "fault-reset": _none,
    "excitation": _excitation,
    "recording": _recording,
    "shutdown": _none,
}


def encode(obj: dict[str, Any]) -> bytes:
    """One reply line (NaN and inf become null: replies are strict JSON)."""
    return (json.dumps(_clean(obj), allow_nan=False, separators=(",", ":")) + "\n").encode("utf-8")


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalar
        return _clean(obj.item())
    if hasattr(obj, "tolist"):
        return _clean(obj.tolist())
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return obj
    return str(obj)


def error_reply(message: str, rid: Any = None) -> dict[str, Any]:
    out: dict[str, Any] = {"ok": False, "error": message}
    if rid is not None:
        out["id"] = rid
    return out
