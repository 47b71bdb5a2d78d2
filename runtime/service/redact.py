"""Error replies about a payload file that never repeat the file's contents.

The daemon may read files its clients cannot (it runs as another user, or with more groups):
a client that names ``/etc/shadow`` as a payload must learn that it is no payload, not its
first line. So the socket's reply says where (file, line), which key when the key is one the
schema knows, and what kind of problem, but no value, no unknown key and no YAML snippet from
the file. The person who may read the file gets the full message with
``avis model --config FILE``, which reads it with their own permissions.
"""
from __future__ import annotations

from avis.config import ConfigError
from avis.config.payload import PAYLOAD_SCHEMA
from avis.config.schema import Section

#: Where a reason starts quoting the file.
_QUOTING = (", got", " got ", "'", '"', "`")


def _known_key(key: str) -> bool:
    node: object = PAYLOAD_SCHEMA
    for part in key.split("."):
        if not isinstance(node, Section) or part not in node.fields:
            return False
        node = node.fields[part]
    return True


def _reason(reason: str) -> str:
    if reason.startswith("is not valid YAML"):
        return "is not valid YAML"
    cut = min((i for i in (reason.find(q) for q in _QUOTING) if i >= 0), default=len(reason))
    return reason[:cut].rstrip(" ,:(")


def redacted(exc: ConfigError) -> str:
    """``FILE:LINE: key 'k': reason`` of a payload error, without anything read from the file."""
    where = exc.file if exc.line is None else f"{exc.file}:{exc.line}"
    key = exc.key
    if key and _known_key(key):
        what = f"key '{key}': {_reason(exc.reason)}"
    elif key:
        what = "a key the payload schema does not know" if exc.reason.startswith("unknown key") else \
            f"a key the payload schema does not know: {_reason(exc.reason)}"
    else:
        what = _reason(exc.reason)
    return f"{where}: {what} (this reply never quotes the file; `avis model --config FILE` shows the full message)"
