"""Every command the README and docs/ show is checked against the code (issue 29: "docs that do
not match a run").

* Every ``avis ...`` command line in a code block is parsed by the real command line: the
  subcommand exists and takes every option written (a synopsis such as ``avis design [--config
  FILE]`` is checked option by option).
* The runnable sequences a reader types first (the README's diagnosis and Silverbox examples,
  identification's simulate -> identify) are executed as written, in a fresh folder with the
  repository's files beside it: the slow sweep runs them all, the default suite the quickest.
  The daemon's commands (``avis run`` on real buses, ``commission``) are covered by hil_tests.
"""
from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from avis.cli import main as cli_main

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
_START = re.compile(r"^(?:\$ )?(?:\.venv/bin/)?(avis|python -m avis\.[\w.]+)\s")


def _code_lines(text: str) -> list[str]:
    """Lines inside fenced blocks and 4-space indented blocks, continuations joined."""
    out: list[str] = []
    fenced = False
    pending = ""
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if not (fenced or line.startswith("    ")):
            pending = ""
            continue
        body = line.strip()
        if pending:
            body = pending + " " + body
            pending = ""
        if body.endswith("\\"):
            pending = body[:-1].strip()
            continue
        out.append(body)
    return out


def documented_commands() -> list[tuple[str, str]]:
    """(file, command) for every avis command line of README.md and docs/*.md."""
    found = []
    for path in DOCS:
        for line in _code_lines(path.read_text(encoding="utf-8")):
            line = re.split(r"\s#\s|\s+#", line, maxsplit=1)[0].strip().rstrip("&").strip()
            if _START.match(line) and "->" not in line and not line.startswith("avis identify rec.csv:"):
                found.append((path.relative_to(REPO).as_posix(), line))
    return found


COMMANDS = documented_commands()


def _subparser(name: str) -> argparse.ArgumentParser:
    parser, subs = cli_main.build_parser()
    import importlib

    importlib.import_module(cli_main.COMMANDS[name][0]).add_arguments(subs[name])
    return subs[name]


def _options_of(parser: argparse.ArgumentParser) -> set[str]:
    opts = set(parser._option_string_actions)  # noqa: SLF001 - argparse keeps no public list
    for action in parser._actions:  # noqa: SLF001
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            for sub in action.choices.values():
                opts |= _options_of(sub)
    return opts


def test_the_docs_show_commands_at_all():
    assert len(COMMANDS) >= 25
    assert {f for f, _ in COMMANDS} >= {"README.md", "docs/runtime.md", "docs/rigs.md", "docs/identification.md"}


@pytest.mark.parametrize("where, command", [c for c in COMMANDS if c[1].startswith(("avis ", "$ avis", ".venv"))],
                         ids=lambda v: v if isinstance(v, str) and len(v) < 40 else None)
def test_every_documented_avis_command_is_one_the_command_line_takes(where, command):
    argv = shlex.split(re.sub(r"^(?:\$ )?(?:\.venv/bin/)?avis\s+", "", command))
    name = argv[0]
    assert name in cli_main.COMMANDS, f"{where}: `{command}`: no command {name!r}"
    sub = _subparser(name)
    synopsis = any(ch in command for ch in "[|") or re.search(r"\b(FILE|DIR|OUT|REC|SRC|HZ|N)\b", command)
    if synopsis:  # a usage form: every option it names must exist
        known = _options_of(sub)
        for opt in re.findall(r"(?<![\w-])(--[a-z][\w-]*)", command):
            assert opt in known, f"{where}: `{command}`: {name} has no option {opt}"
        return
    try:
        sub.parse_args(argv[1:])
    except SystemExit as exc:  # argparse printed why
        pytest.fail(f"{where}: `{command}` is refused by the command line (exit {exc.code})")


# -- executed as written -------------------------------------------------------------------------
def _run(cwd: Path, command: str, timeout_s: float = 600.0) -> subprocess.CompletedProcess:
    argv = shlex.split(command)
    if argv[0] == "avis":
        argv = [sys.executable, "-m", "avis", *argv[1:]]
    elif argv[:2] == ["python", "-m"]:
        argv = [sys.executable, *argv[1:]]
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    done = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=timeout_s, env=env, check=False)
    assert done.returncode == 0, f"`{command}` exited {done.returncode}:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}"
    return done


@pytest.fixture()
def clone_dir(tmp_path):
    """A folder that looks like a fresh clone's root: the repository's config and test data."""
    for part in ("config", "tests/data"):
        (tmp_path / part).parent.mkdir(parents=True, exist_ok=True)
        shutil.copytree(REPO / part, tmp_path / part)
    return tmp_path


def _sequence(where: str, first: str, count: int) -> list[str]:
    cmds = [c for f, c in COMMANDS if f == where]
    start = next(i for i, c in enumerate(cmds) if c.startswith(first))
    return cmds[start:start + count]


def test_the_readme_silverbox_commands_run_as_written(clone_dir):
    """README's real-data example: import the repository's Silverbox file, then diagnose it."""
    cmds = _sequence("README.md", "avis import tests/data/silverbox", 2)
    assert cmds[1].startswith("avis diagnose sb/silverbox.csv")
    (clone_dir / "sb").mkdir(exist_ok=True)  # the commands write into sb/ (avis makes no folders up)
    for command in cmds:
        _run(clone_dir, command)
    assert (clone_dir / "sb" / "diag.json").is_file() and (clone_dir / "sb" / "report" / "index.html").is_file()


@pytest.mark.slow
def test_the_readme_diagnosis_example_runs_as_written(clone_dir):
    cmds = _sequence("README.md", "python -m avis.tools.diagnosis.concealed --case plate_flex", 2)
    for command in cmds:
        _run(clone_dir, command)
    assert (clone_dir / "out.json").is_file()


@pytest.mark.slow
def test_the_identification_example_runs_as_written(clone_dir):
    cmds = _sequence("docs/identification.md", "avis simulate --out rec.csv", 2)
    for command in cmds:
        _run(clone_dir, command)
    assert (clone_dir / "updated.yaml").is_file() and (clone_dir / "id.json").is_file()
