"""Pieces shared by the command modules: the --config option, output folders, JSON output."""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator

from avis.atomic import write_json_atomic
from avis.jsonable import to_jsonable
from avis.errors import InputError

if TYPE_CHECKING:  # avis.config imports the plant (python-control, scipy): only when a command loads one
    from avis.config import PayloadConfig


class CommandError(InputError):
    """A command cannot do its job; the message says why. Exit status 2."""


def add_config_argument(parser: argparse.ArgumentParser, from_recording: bool = False) -> None:
    """``--config FILE``; ``from_recording``: a command on a recording, whose default is the
    payload its sidecar names (not the embedded default), as identify and diagnose do."""
    # The file's name, not avis.config.default_config_path(): --help starts without the plant.
    default = ("the payload the recording's sidecar names; a rig file (avis-rig/1) for a rig" if from_recording
               else "the embedded default.yaml")
    parser.add_argument("--config", metavar="FILE", default=None, help=f"payload YAML (default: {default})")


def add_output_argument(parser: argparse.ArgumentParser, default: str = "avis-out") -> None:
    parser.add_argument("--out", metavar="DIR", default=default, help=f"folder for plots (default: ./{default})")


def load_config(args: argparse.Namespace) -> PayloadConfig:
    """Load --config or the default; a ConfigError becomes a CommandError with its message."""
    from avis.config import ConfigError, load_payload

    try:
        return load_payload(args.config)
    except ConfigError as exc:
        raise CommandError(str(exc)) from None


def output_dir(path: str | Path) -> Path:
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    return out


def print_json(obj: Any) -> None:
    json.dump(to_jsonable(obj), sys.stdout, indent=2)
    sys.stdout.write("\n")


def add_json_argument(parser: argparse.ArgumentParser, what: str, *, bare: bool = False) -> None:
    """``--json OUT``: ``what`` as JSON into the file OUT, or with ``-`` to stdout (and nothing else
    there: messages and progress go to stderr). ``bare``: ``--json`` without a value means stdout
    too (the commands whose flag printed JSON before it took a file)."""
    kw: dict[str, Any] = {"nargs": "?", "const": "-"} if bare else {}
    parser.add_argument("--json", metavar="OUT", default=None, **kw,
                        help=f"write {what} as JSON to OUT ('-'{' or no value' if bare else ''}: to stdout, "
                             "nothing else printed there)")


def json_to_stdout(args: argparse.Namespace) -> bool:
    """``--json -``: stdout carries the JSON document alone."""
    return getattr(args, "json", None) == "-"


def write_json(obj: Any, dest: str | Path) -> Path | None:
    """Write ``obj`` as JSON to ``dest``: ``-`` is stdout (returns None), else a file written
    under a temporary name and moved into place (never half-written; returns its path).

    Raises
    ------
    CommandError
        The file cannot be written (the message names it).
    """
    if str(dest) == "-":
        print_json(obj)
        return None
    path = Path(dest)
    if path.is_dir():
        raise CommandError(f"--json {path}: is a directory")
    _writable_dir(path.absolute().parent, "--json", path)
    try:
        return write_json_atomic(path, obj)
    except OSError as exc:
        raise CommandError(f"--json {path}: cannot write: {exc.strerror or exc}") from None
    return path


#: Options that name a file a command writes, and options that name a folder it fills.
OUTPUT_FILE_OPTIONS = {"json": "--json", "write_config": "--write-config", "uff_out": "--uff-out",
                       "mat_out": "--mat-out"}
OUTPUT_DIR_OPTIONS = {"report": "--report"}


def _writable_dir(folder: Path, option: str, path: Path) -> None:
    if not folder.is_dir():
        raise CommandError(f"{option} {path}: the directory {folder} does not exist (create it first: "
                           "avis writes into directories that are there, it does not make them up)")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise CommandError(f"{option} {path}: the directory {folder} is not writable by this user")


def check_output_paths(args: argparse.Namespace) -> None:
    """Check every output path of a command before it does its work.

    A file option (:data:`OUTPUT_FILE_OPTIONS`) must name a file in a folder that exists and is
    writable (never a folder; ``-`` is stdout); a folder option (:data:`OUTPUT_DIR_OPTIONS`) a
    writable folder, or a new one in a folder that exists. Found here, an unwritable ``--json``
    costs nothing instead of a fit's minutes, and a typo in a path never creates a tree of folders.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line; options it lacks are skipped.

    Raises
    ------
    CommandError
        Naming the option, the path and what is wrong.
    """
    for attr, option in OUTPUT_FILE_OPTIONS.items():
        value = getattr(args, attr, None)
        if not isinstance(value, str) or value in ("", "-"):
            continue
        path = Path(value)
        if path.is_dir():
            raise CommandError(f"{option} {path}: is a directory (give a file name)")
        if path.exists() and not os.access(path, os.W_OK):
            raise CommandError(f"{option} {path}: exists and is not writable")
        _writable_dir(path.absolute().parent, option, path)
    for attr, option in OUTPUT_DIR_OPTIONS.items():
        value = getattr(args, attr, None)
        if not isinstance(value, str) or not value:
            continue
        path = Path(value)
        if path.exists() and not path.is_dir():
            raise CommandError(f"{option} {path}: exists and is not a directory")
        _writable_dir(path if path.is_dir() else path.absolute().parent, option, path)


def report_result(args: argparse.Namespace, doc: dict[str, Any], text: str) -> None:
    """A command's result: ``text`` for people on stdout, and with ``--json OUT`` the document
    ``doc`` too (``--json -``: the JSON alone on stdout, the text on stderr).

    Parameters
    ----------
    args : argparse.Namespace
        The command's arguments (``json`` from :func:`add_json_argument`, absent or None: text only).
    doc : dict
        The result as JSON-ready data (numbers with units in their keys).
    text : str
        The same result as lines for people.
    """
    dest = getattr(args, "json", None)
    if dest == "-":
        print(text, file=sys.stderr)
        print_json(doc)
        return
    print(text)
    if dest:
        print(f"wrote {write_json(doc, dest)}")


def fmt_us(value: float | None, digits: int = 1) -> str:
    """A timing figure in microseconds for people; ``n/a`` before the loop has measured it."""
    return "n/a" if value is None else f"{value:.{digits}f}"


def fail(message: str) -> int:
    print(f"avis: error: {message}", file=sys.stderr)
    return 2


def progress_wanted(quiet: bool = False) -> bool:
    """Whether to draw a progress bar: only on a terminal, and never with ``--quiet``.

    A bar redraws with carriage returns; into a captured log (stderr a file or a pipe) it is
    hundreds of lines of noise, so a non-terminal stderr gets none (the result lines still come).

    Parameters
    ----------
    quiet : bool
        The command's ``--quiet`` (or an output that owns the terminal, e.g. ``--json -``).

    Returns
    -------
    bool
        True when stderr is a terminal and the command is not quiet.
    """
    return not quiet and sys.stderr.isatty()


@contextlib.contextmanager
def busy(what: str, quiet: bool) -> Iterator[None]:
    """A progress line with the elapsed time for a step of unknown length, cleared when done
    (drawn only where :func:`progress_wanted` says so)."""
    if not progress_wanted(quiet):
        yield
        return
    import threading

    from tqdm import tqdm

    stop = threading.Event()
    with tqdm(desc=what, bar_format="{desc}: {elapsed}", file=sys.stderr, leave=False) as bar:
        def tick() -> None:
            while not stop.wait(0.5):
                bar.refresh()  # the elapsed time moves while the step runs

        ticker = threading.Thread(target=tick, daemon=True)
        ticker.start()
        try:
            yield
        finally:
            stop.set()
            ticker.join()
