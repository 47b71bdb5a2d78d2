"""The structure docs/architecture.md describes, checked on the code.

The import rules are written once, in the document's ``import-rules`` block, and this test
reads them from there: every ``import avis...`` / ``from avis... import`` in every module
(function-level imports included, read from the syntax tree) must be allowed by the rule of
its package; every module must have a rule (a module at the package root gets its own line:
no module falls back to "anything"); every arrow the document draws must be one the code
really has (a stale arrow fails); and every module must be named in the document's tree.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import avis

DOC = Path(__file__).resolve().parent.parent / "docs" / "architecture.md"
ANY = "*"


def _doc_block(marker: str) -> str:
    """The fenced block that follows ``<!-- marker -->`` in the document."""
    text = DOC.read_text(encoding="utf-8")
    m = re.search(rf"<!-- {re.escape(marker)} -->\s*```\w*\n(.*?)```", text, re.S)
    assert m, f"{DOC}: no fenced block after <!-- {marker} -->"
    return m.group(1)


def _rules() -> dict[str, set[str]]:
    """package -> the avis packages it may import (itself always allowed), from the document."""
    rules: dict[str, set[str]] = {}
    for n, line in enumerate(_doc_block("import-rules").splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        name, arrow, targets = line.partition("->")
        assert arrow, f"{DOC}: import-rules line {n}: 'PACKAGE -> TARGETS' expected, got {line!r}"
        items = {t.strip() for t in targets.replace("(nothing)", "").split(",") if t.strip()}
        assert name.strip() not in rules, f"{DOC}: import-rules line {n}: {name.strip()} has two rules"
        rules[name.strip()] = items
    return rules


#: package -> what it may import, as docs/architecture.md states it. Longest prefix wins.
ALLOWED: dict[str, set[str]] = _rules()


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
    # The root rule "avis" is the package's __init__ alone: a root module (avis/foo.py) without a
    # line of its own would otherwise inherit "itself", that is everything under avis.
    if best == "avis" and module != "avis":
        best = None
    assert best is not None, f"{module}: no import rule; give its package a line in docs/architecture.md"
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
    if ANY in allowed:
        return
    mine = own if own != "avis" else "avis.__init__"
    bad = [f"{path.name}:{line}: imports {name}" for line, name in _imports(path)
           if not _inside(name, mine) and not any(_inside(name, a) for a in allowed)]
    assert not bad, f"{module} ({own} may import {sorted(allowed)}):\n" + "\n".join(bad)


def test_no_relative_imports():
    """Absolute imports only: a moved module keeps meaning what it says."""
    rel = [f"{p}:{n.lineno}" for _, p in MODULES for n in ast.walk(ast.parse(p.read_text()))
           if isinstance(n, ast.ImportFrom) and n.level > 0]
    assert not rel, rel


def test_every_arrow_of_the_document_is_in_the_code():
    """An arrow the document draws that no import realises is a stale arrow: remove it."""
    used: dict[str, set[str]] = {r: set() for r in ALLOWED}
    for module, path in MODULES:
        own, allowed = _rule(module)
        for _, name in _imports(path):
            used[own] |= {a for a in allowed if _inside(name, a)}
    stale = [f"{r} -> {a}" for r, allowed in ALLOWED.items() for a in sorted(allowed - used[r]) if a != ANY]
    assert not stale, f"{DOC} draws arrows the code does not have: {stale}"


def test_every_module_is_named_in_the_tree():
    """The document's tree names every module (its file name, in its folder's entry)."""
    tree = _doc_block("module-tree")
    words = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", tree))
    missing = [str(path.relative_to(DOC.parent.parent)) for _, path in MODULES
               if path.stem != "__init__" and path.stem not in words]
    assert not missing, f"{DOC}: the tree does not name {missing}"
