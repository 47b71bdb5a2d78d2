"""Files written whole or not at all: a temporary name beside the target, then ``os.replace``.

A reader (another process, a crash, a Ctrl-C half way) only ever sees the old file or the new
one. One home for what the command line, commissioning and the reports all need.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

from avis.jsonable import to_jsonable


def current_umask() -> int:
    """The process's umask, read without changing it (``/proc/self/status``; where that is
    missing, set and restored at once).

    Returns
    -------
    int
        The umask bits (e.g. ``0o022``).
    """
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o077)  # pragma: no cover - not Linux: a brief, restrictive window
    os.umask(mask)
    return mask


def write_atomic(path: str | Path, write: Callable[[Path], object], suffix: str = "") -> Path:
    """Write a file through ``write(tmp_path)`` and move it into place.

    Parameters
    ----------
    path : str or Path
        The target; its folder is created when missing.
    write : callable
        Writes the whole content to the temporary path it is given.
    suffix : str
        The temporary file's ending (``.npz`` for numpy, which adds it when missing).

    Returns
    -------
    Path
        The target.

    Raises
    ------
    OSError
        When the folder or the file cannot be written; the target is then unchanged and no
        temporary file is left behind.
    """
    path = Path(path)
    folder = path.resolve().parent
    folder.mkdir(parents=True, exist_ok=True)
    import tempfile  # here: `avis ctl` imports this module and never writes a file

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}-", suffix=suffix, dir=folder)
    os.close(fd)
    try:
        write(Path(tmp))
        # mkstemp makes the file 0600; a file written by a command gets the user's umask, as one
        # opened with open() would (a JSON beside a 0644 report must not be private alone).
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`write_atomic`)."""
    return write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_json_atomic(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON (numpy values and dataclasses converted) atomically."""
    return write_text_atomic(path, json.dumps(to_jsonable(obj), indent=2) + "\n")
