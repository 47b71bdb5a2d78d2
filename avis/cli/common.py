"""Pieces shared by the command modules: the --config option, output folders, JSON output."""
from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path
from typing import Any, Iterator


from avis.jsonable import to_jsonable
from avis.config import ConfigError, PayloadConfig, default_config_path, load_payload
from avis.errors import InputError


class CommandError(InputError):
    """A command cannot do its job; the message says why. Exit status 2."""


def add_config_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", default=None,
                        help=f"payload YAML (default: the embedded {default_config_path().name})")


def add_output_argument(parser: argparse.ArgumentParser, default: str = "avis-out") -> None:
    parser.add_argument("--out", metavar="DIR", default=default, help=f"folder for plots (default: ./{default})")


def load_config(args: argparse.Namespace) -> PayloadConfig:
    """Load --config or the default; a ConfigError becomes a CommandError with its message."""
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
