"""The allowed import directions between packages (docs/architecture.md), checked on the code.

Every ``import avis...`` / ``from avis... import`` in every module (function-level imports
included, read from the syntax tree) must point down the layering: plant at the bottom, the
command line and the benchmarks at the top, nothing but those two importing the runtime.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

import avis

#: package -> the avis packages it may import (itself always allowed). Longest prefix wins.
ALLOWED: dict[str, set[str]] = {
    "avis": set(),
    "avis.errors": set(),
    "avis.jsonable": set(),
    "avis.kernels": {"avis._kernels"},
    "avis.units": {"avis.errors"},
    "avis.recording": {"avis.errors", "avis.kernels", "avis.archive", "avis.units"},
    "avis.archive": {"avis.errors", "avis.recording"},
    "avis.client": {"avis.errors"},
    "avis.atomic": {"avis.jsonable"},
    "avis.plant": {"avis.errors"},
    "avis.config": {"avis.plant", "avis.errors"},
    "avis.controllers": {"avis.plant", "avis.config", "avis.errors", "avis.kernels", "avis.jsonable"},
    "avis.drivers": {"avis.plant", "avis.config", "avis.errors"},
    "avis.drivers.sim": {"avis.drivers", "avis.plant", "avis.config", "avis.errors", "avis.kernels",
                         "avis.recording", "avis.jsonable"},
    "avis.drivers.emulators": {"avis.drivers", "avis.plant", "avis.config", "avis.errors", "avis.kernels",
                               "avis.recording", "avis.jsonable"},
    "avis.runtime": {"avis.plant", "avis.controllers", "avis.config", "avis.drivers", "avis.recording",
                     "avis.archive", "avis.kernels", "avis.errors", "avis.jsonable", "avis.client"},
    "avis.tools": {"avis.plant", "avis.controllers", "avis.config", "avis.drivers",
                   "avis.recording", "avis.errors", "avis.jsonable", "avis.kernels", "avis.atomic"},
    "avis.workflows": {"avis.plant", "avis.controllers", "avis.config", "avis.drivers", "avis.runtime",
                       "avis.tools", "avis.recording", "avis.errors", "avis.jsonable", "avis.atomic",
                       "avis.client"},
    "avis.cli": {"avis"},
    "avis.bench": {"avis"},
    "avis.__main__": {"avis.cli"},
}


def _package_dirs() -> dict[str, Path]:
    """Module name prefix -> folder, from the installed package's own mapping."""
    root = Path(avis.__file__).resolve().parent
    repo = root.parent
    dirs = {"avis": root}
    for top in ("plant", "controllers", "drivers", "runtime", "tools", "config"):
        dirs[f"avis.{top}"] = repo / top
    return dirs


def _modules() -> list[tuple[str, Path]]:
    out = []
    for prefix, folder in _package_dirs().items():
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            if prefix == "avis" and parts and parts[0] in {"plant", "controllers", "drivers", "runtime",
                                                             "tools", "config"}:
                continue
            out.append((".".join([prefix, *parts]), path))
    return out


def _rule(module: str) -> tuple[str, set[str]]:
    best = max((p for p in ALLOWED if module == p or module.startswith(p + ".")), key=len, default=None)
    assert best is not None, f"{module}: no import rule; add its package to ALLOWED and docs/architecture.md"
    return best, ALLOWED[best]


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "avis"]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split(".")[0] == "avis":
                # ``from avis import kernels`` imports the submodule avis.kernels.
                names = [f"{node.module}.{a.name}" if node.module == "avis" else node.module for a in node.names]
                found += [(node.lineno, n) for n in names]
    return found


def _inside(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


MODULES = _modules()


def test_every_module_is_found():
    names = {m for m, _ in MODULES}
    assert {"avis.plant.model", "avis.runtime.loop", "avis.cli.main", "avis.recording"} <= names


@pytest.mark.parametrize("module,path", MODULES, ids=[m for m, _ in MODULES])
def test_imports_point_down_the_layers(module, path):
    own, allowed = _rule(module)
    bad = [f"{path.name}:{line}: imports {name}" for line, name in _imports(path)
           if not _inside(name, own) and not any(_inside(name, a) for a in allowed)]
    assert not bad, f"{module} ({own} may import {sorted(allowed)}):\n" + "\n".join(bad)


def test_no_relative_imports():
    """Absolute imports only: a moved module keeps meaning what it says."""
    rel = [f"{p}:{n.lineno}" for _, p in MODULES for n in ast.walk(ast.parse(p.read_text()))
           if isinstance(n, ast.ImportFrom) and n.level > 0]
    assert not rel, rel
