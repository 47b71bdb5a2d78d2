"""Pieces shared by the command modules: the --config option, output folders, JSON output."""
from __future__ import annotations

import argparse
import contextlib
import json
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


def add_config_argument(parser: argparse.ArgumentParser) -> None:
    # The file's name, not avis.config.default_config_path(): --help starts without the plant.
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="payload YAML (default: the embedded default.yaml)")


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
    try:
        return write_json_atomic(path, obj)
    except OSError as exc:
        raise CommandError(f"--json {path}: cannot write: {exc.strerror or exc}") from None
    return path


def fmt_us(value: float | None, digits: int = 1) -> str:
    """A timing figure in microseconds for people; ``n/a`` before the loop has measured it."""
    return "n/a" if value is None else f"{value:.{digits}f}"


def fail(message: str) -> int:
    print(f"avis: error: {message}", file=sys.stderr)
    return 2


@contextlib.contextmanager
def busy(what: str, quiet: bool) -> Iterator[None]:
    """A progress line with the elapsed time for a step of unknown length, cleared when done."""
    if quiet:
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
