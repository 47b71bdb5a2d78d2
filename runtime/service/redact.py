"""Error replies about a payload file that never repeat the file's contents.

The daemon may read files its clients cannot (it runs as another user, or with more groups):
a client that names ``/etc/shadow`` as a payload must learn that it is no payload, not its
first line. So the socket's reply says where (file, line), which key when the key is one the
schema knows, and what kind of problem, but no value, no unknown key and no YAML snippet from
the file. The person who may read the file gets the full message with
``avis model --config FILE``, which reads it with their own permissions.
"""
from __future__ import annotations

import re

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


#: Reasons about the file itself rather than its contents (safe_read.read_bounded's).
_FILE_LEVEL = ("cannot read file", "is a ", "is not a regular", "could not be read within", "is more than")
_FILE_SIZE = re.compile(r"^is \d+ bytes")


def redacted(exc: ConfigError) -> str:
    """``FILE:LINE: key 'k': reason`` of a payload error, without anything read from the file.

    Whether the file exists, is unreadable to the daemon, is a FIFO or a device, or how large it
    is, is not said either: one answer for all of them, so the socket is no probe of files the
    client cannot see (the daemon's log has the exact reason).
    """
    if exc.line is None and exc.key is None and (exc.reason.startswith(_FILE_LEVEL) or _FILE_SIZE.match(exc.reason)):
        return (f"{exc.file}: the daemon cannot load this as a payload file (missing, not readable to it, or not a "
                "regular file of at most 256 kB); `avis model --config FILE` shows why")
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
