"""One error family for the whole project.

Every error avis raises on purpose derives from :class:`AvisError`, so a caller (the command
line, the daemon, a lab script) can tell "avis refused this, and says why" from a bug. Errors
about a place in a file (a payload YAML, a recording, a UFF file, an imported CSV) derive from
:class:`LocatedError`, which carries the file, the line and the item (key or column) and puts
them first in the message, ``FILE:LINE: key 'x': what is wrong``, the form editors jump to.

The command line maps :class:`InputError` (unusable input: the user can fix it) to exit status
2 in one place (:mod:`avis.cli.main`); anything else that escapes is a bug and keeps its
traceback.

Classes keep :class:`ValueError` as a second base where they always had it, so code that
catches ``ValueError`` around a parser keeps working.
"""
from __future__ import annotations


class AvisError(Exception):
    """Root of every error avis raises on purpose."""


class InputError(AvisError):
    """Input the user can fix (a file, an option, a request) is not acceptable.

    The command line turns it into ``avis: error: <message>`` and exit status 2.
    """


class LocatedError(InputError, ValueError):
    """An error at a place in a file.

    Parameters
    ----------
    message : str
        What is wrong, for a person.
    file : str
        The file's path as the user gave it.
    line : int, optional
        1-based line number, when the error sits on one line.
    item_label : str, optional
        How the item is named in the message (``"key"``, ``"column"``).
    item : str, optional
        The key or column name.
    """

    def __init__(self, message: str, file: str, line: int | None = None, *,
                 item_label: str = "key", item: str | None = None):
        self.file, self.line, self.reason = file, line, message
        where = file if line is None else f"{file}:{line}"
        what = f" {item_label} '{item}':" if item else ""
        super().__init__(f"{where}:{what} {message}")


def yaml_problem(exc: Exception) -> tuple[str, int | None]:
    """What a YAML parser error says and the 1-based line where the mistake is.

    PyYAML marks where it noticed the problem, which for a key without its ``:`` is a line or
    more after the mistake ("could not find expected ':'", noticed at the next key); its
    context mark ("while scanning a simple key") is the line the key is on, so that one is
    named. Works on any exception with PyYAML's mark attributes (no yaml import here).
    """
    problem = getattr(exc, "problem", None) or str(exc)
    mark = getattr(exc, "problem_mark", None)
    context, context_mark = getattr(exc, "context", None) or "", getattr(exc, "context_mark", None)
    if context_mark is not None and "simple key" in context:
        mark = context_mark
        problem = f"{problem} (a key without its ':'?)"
    return f"is not valid YAML: {problem}", (mark.line + 1 if mark is not None else None)
