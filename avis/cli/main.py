"""The ``avis`` command line: one subcommand per module, imported only when it is used.

Each command module exposes ``add_arguments(parser)`` and ``run(args) -> int``. Importing
lazily keeps ``avis ctl status`` fast and lets a command whose optional dependency is missing
fail alone, with a clear message, instead of breaking every other command.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import Sequence

from avis.cli.common import check_output_paths, fail
from avis.errors import InputError

#: name -> (module, one-line help). Modules live in the package that does the work.
COMMANDS: dict[str, tuple[str, str]] = {
    "model": ("avis.cli.model", "modal frequencies, static deflection and passive transmissibility of a payload"),
    "design": ("avis.cli.design", "design and check both controllers for a payload"),
    "run": ("avis.cli.run", "run the controller daemon in the foreground"),
    "demo": ("avis.cli.demo", "run the daemon against the simulated plant: passive, active, payload swap"),
    "ctl": ("avis.cli.ctl", "talk to a running daemon over its control socket"),
    "simulate": ("avis.cli.simulate", "write a recording of the simulated plant"),
    "identify": ("avis.cli.identify", "FRFs and model updating from a recording or UFF file"),
    "import": ("avis.cli.import_", "turn a CSV file from another acquisition system into a recording"),
    "diagnose": ("avis.cli.diagnose", "locate and name the physics a recording shows and the model lacks"),
    "commission": ("avis.cli.commission", "commission a table against a running daemon: excite, identify, update, "
                                          "redesign, swap in, verify, report"),
    "emulate": ("avis.cli.emulate", "play the CAN or serial DAQ hardware with the simulated plant behind it"),
    "bench": ("avis.cli.bench", "benchmarks of the hot path, drivers and offline tools"),
    "export": ("avis.cli.export", "convert a recording between CSV and the HDF5 archive"),
    "completion": ("avis.cli.completion", "print the shell completion script (bash, zsh, tcsh)"),
}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("avis")
    except PackageNotFoundError:  # pragma: no cover - running from a tree that is not installed
        return "unknown"


class _VersionAction(argparse.Action):
    """``--version``, looked up when asked for: importlib.metadata costs 60 ms of every start."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str = "show program's version number and exit") -> None:
        super().__init__(option_strings=option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: object,
                 option_string: str | None = None) -> None:
        print(f"avis {_version()}")  # to stdout, as argparse's own version action
        parser.exit()


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    # allow_abbrev=False everywhere: `avis run --rat 2000` must be an error, not --rate (an option
    # added later would silently change what an abbreviation in a lab's script means).
    parser = argparse.ArgumentParser(prog="avis", description="Controller runtime for an active vibration isolation table.",
                                     allow_abbrev=False)
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers = {}
    for name, (_, help_text) in COMMANDS.items():
        subparsers[name] = sub.add_parser(name, help=help_text, description=help_text, allow_abbrev=False)
    return parser, subparsers


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``avis`` command; returns the process exit status.

    Exit status: 0 done, 2 unusable input (any :class:`avis.errors.InputError` that a command
    lets through is reported here, in one place, as ``avis: error: <message>``), 130 on Ctrl-C.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, subparsers = build_parser()
    # Find the command first so only its module is imported.
    name = next((a for a in argv if not a.startswith("-")), None)
    if name is None or name not in COMMANDS:
        if name is None and not argv:
            parser.print_usage(sys.stderr)
            print("avis: error: a command is required (avis --help lists them)", file=sys.stderr)
            return 2
        try:
            parser.parse_args(argv)  # --help, --version, or an unknown command: argparse says which
        except SystemExit as exc:
            return int(exc.code or 0)
        parser.print_help()
        return 0
    module_name = COMMANDS[name][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.startswith("avis"):
            print(f"avis {name}: not available in this build ({exc.name} missing)", file=sys.stderr)
            return 2
        raise
    module.add_arguments(subparsers[name])
    args, extra = parser.parse_known_args(argv)
    if extra:  # the command's own usage, not the top level's: that is where the option belongs
        subparsers[name].error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        check_output_paths(args)  # before the work: a fit must not run for an unwritable --json
        return int(module.run(args) or 0)
    except InputError as exc:
        return fail(str(exc))
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # `avis ctl status | head -2`: the reader went away; no traceback, and none from the
        # interpreter flushing stdout at exit either (stdout goes to /dev/null).
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 141  # 128 + SIGPIPE, what a shell reports for a command killed by the pipe


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
