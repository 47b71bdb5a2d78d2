"""The public API documents its parameters, numpydoc style, with units (in the spirit of
python-control's docstring test: what a user reaches from a package's ``__all__`` must say
what every argument is, and a documented argument must exist).

A parameter counts as documented when the docstring's ``Parameters`` (or ``Other
Parameters``) section has an entry ``name : type`` for it. A number (annotated ``float`` or an
array) must carry its unit: in its name (``rate_hz``, ``force_N``, ``mass_kg``), or in brackets
in its entry (``[s]``, ``[-]`` for a pure number), or in its name's word ``samples``/``ratio``.
"""
from __future__ import annotations

import dataclasses
import importlib
import inspect
import re
from typing import Any, Callable, Iterator

import pytest

#: The packages whose ``__all__`` is the public API.
PUBLIC = ("avis", "avis.plant", "avis.config", "avis.controllers", "avis.drivers", "avis.drivers.can",
          "avis.drivers.serial", "avis.drivers.sim")

#: Name endings that state a unit (SI, or the recording format's and the payload files').
UNIT_NAME = re.compile(r"(_(hz|s|ms|us|m|mm|kg|kgm2|n|ns|v|rad|deg|db|samples|pct|w|j|per_\w+|m_per_s2|"
                       r"n_per_m|ns_per_m|n_per_s|bytes|bits|count|ratio|factor))$|^(n|seed|bits|count)$|"
                       r"^(n|num)_|_n$|samples", re.I)
SECTION = re.compile(r"^(Parameters|Other Parameters)\n-+\n(.*?)(?=^\S[^\n]*\n-+\n|\Z)", re.M | re.S)
ENTRY = re.compile(r"^(\*{0,2}[A-Za-z_][A-Za-z0-9_]*(?:\s*,\s*\*{0,2}[A-Za-z_][A-Za-z0-9_]*)*)\s*(?::\s*(.*))?$")


def documented(doc: str) -> dict[str, str]:
    """Parameter name -> its entry's text (type line and description), from numpydoc sections."""
    out: dict[str, str] = {}
    for m in SECTION.finditer(inspect.cleandoc(doc)):
        current: list[str] = []
        for line in m.group(2).splitlines():
            if line and not line[0].isspace():
                e = ENTRY.match(line.strip())
                if e is None:
                    continue
                current = [n.strip().lstrip("*") for n in e.group(1).split(",")]
                for n in current:
                    out[n] = e.group(2) or ""
            elif current and line.strip():
                for n in current:
                    out[n] += " " + line.strip()
    return out


def _numeric(annotation: Any) -> bool:
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    return bool(re.search(r"\b(float|ndarray|ArrayLike|NDArray)\b", str(text)))


def _problems(fn: Callable[..., Any], where: str, doc: str | None) -> list[str]:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return []
    params = [p for p in sig.parameters.values() if p.name not in ("self", "cls")]
    if not params:
        return []
    if not doc:
        return [f"{where}: no docstring for parameters {[p.name for p in params]}"]
    entries = documented(doc)
    out = []
    for p in params:
        if p.name not in entries:
            out.append(f"{where}: parameter {p.name!r} is not documented")
        elif _numeric(p.annotation) and not UNIT_NAME.search(p.name) and "[" not in entries[p.name]:
            out.append(f"{where}: number {p.name!r} states no unit (name it, or [unit] in its entry)")
    names = {p.name for p in params}
    out += [f"{where}: documents {n!r}, which it does not take" for n in entries if n not in names
            and n not in ("args", "kwargs")]
    return out


def constructor_doc(cls: type, init: Callable[..., Any]) -> str:
    """The text that documents a constructor: ``__init__``'s docstring and the class's.

    numpydoc lets the class docstring hold the constructor's Parameters. Each part is
    dedented on its own: joined first, a class docstring whose summary line is unindented
    would keep its sections indented and hide them from :func:`documented`.
    """
    return inspect.cleandoc(init.__doc__ or "") + "\n\n" + inspect.cleandoc(cls.__doc__ or "")


def _api() -> Iterator[tuple[str, Any]]:
    for pkg in PUBLIC:
        mod = importlib.import_module(pkg)
        for name in getattr(mod, "__all__", ()):
            yield f"{pkg}.{name}", getattr(mod, name)


def _checks() -> Iterator[tuple[str, Callable[[], list[str]]]]:
    seen: set[int] = set()
    for where, obj in _api():
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        if inspect.isfunction(obj):
            yield where, lambda obj=obj, where=where: _problems(obj, where, obj.__doc__)
        elif inspect.isclass(obj) and not issubclass(obj, BaseException):
            if not dataclasses.is_dataclass(obj) and "__init__" in vars(obj):
                init = vars(obj)["__init__"]
                yield f"{where}()", lambda obj=obj, init=init, where=where: _problems(
                    init, f"{where}()", constructor_doc(obj, init))
            for mname, meth in vars(obj).items():
                if mname.startswith("_") or not inspect.isfunction(meth):
                    continue
                yield f"{where}.{mname}", lambda meth=meth, w=f"{where}.{mname}": _problems(meth, w, meth.__doc__)


CHECKS = dict(_checks())


@pytest.mark.parametrize("where", sorted(CHECKS))
def test_public_parameters_are_documented_with_units(where):
    problems = CHECKS[where]()
    assert not problems, "\n".join(problems)


def test_the_parser_reads_numpydoc():
    doc = """Summary.

    Parameters
    ----------
    rate_hz : float
        The rate.
    a, b : int
        Two at once,
        over two lines.
    **kwargs
        The rest.

    Returns
    -------
    x : float
        Not a parameter.
    """
    got = documented(doc)
    assert set(got) == {"rate_hz", "a", "b", "kwargs"} and "over two lines" in got["a"]


def test_the_check_finds_an_undocumented_or_unitless_parameter():
    def f(rate_hz: float, gain: float, label: str) -> None:
        """Summary.

        Parameters
        ----------
        rate_hz : float
            Rate.
        gain : float
            A gain.
        other : int
            Gone.
        """
    probs = _problems(f, "f", f.__doc__)
    assert any("'label' is not documented" in p for p in probs)
    assert any("'gain' states no unit" in p for p in probs)
    assert any("documents 'other'" in p for p in probs)
    assert not any("rate_hz" in p for p in probs)


def test_a_constructor_may_be_documented_in_its_class_docstring():
    class Documented:
        """Summary on the first line, as everywhere in the package.

        Parameters
        ----------
        rate_hz : float
            Rate.
        """

        def __init__(self, rate_hz: float, gain: float) -> None:
            pass

    probs = _problems(Documented.__init__, "Documented()", constructor_doc(Documented, Documented.__init__))
    assert probs == ["Documented(): parameter 'gain' is not documented"]
