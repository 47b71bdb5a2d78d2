"""A small declarative schema for payload YAML files, with errors that name file, line and key.

Why not jsonschema: its errors carry a JSON path but no line number, and the line is what a
person editing a YAML file needs. The schema here is a tree of :class:`Section` and
:class:`Field`; :func:`validate` walks the composed YAML node tree (which keeps line marks)
against it and returns plain values with defaults filled in.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import yaml
from avis.errors import LocatedError


class ConfigError(LocatedError):
    """A configuration file is not acceptable. The message names file, line and key."""

    def __init__(self, message: str, file: str = "<config>", line: int | None = None, key: str | None = None):
        self.key = key
        super().__init__(message, file, line, item_label="key", item=key)


def line_of(lines: Mapping[str, int], key: str) -> int | None:
    """The line of a dotted key, or of its nearest parent that is in the file.

    Parameters
    ----------
    lines : mapping of str to int
        ``dotted.key -> line`` as :func:`validate` records it for the keys present in a file.
    key : str
        Dotted key such as ``geometry.a_m``.

    Returns
    -------
    int or None
        The 1-based line; None when neither the key nor a parent is in the file (a default
        filled in by the schema).
    """
    probe = key
    while probe:
        if probe in lines:
            return lines[probe]
        probe = probe.rpartition(".")[0]
    return None


@dataclass(frozen=True)
class Field:
    """One leaf value.

    ``kind`` is one of ``float`` (ints accepted), ``int``, ``str``, ``bool``, ``float_list``,
    ``str_list``. ``gt``/``ge``/``lt``/``le`` bound numbers (and every element of a list);
    ``choices`` restricts values; ``length`` fixes a list's length.
    """

    kind: str
    doc: str = ""
    required: bool = True
    default: Any = None
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple[Any, ...] | None = None
    length: int | None = None
    nullable: bool = False


@dataclass(frozen=True)
class Section:
    """A mapping of named fields and subsections. Unknown keys are errors.

    ``deferred``: the subsections are registered by a layer above config (the controller designs
    register theirs in :data:`avis.config.schema_controllers.CONTROLLERS`); while
    ``deferred()`` is true (that layer not imported yet) a subsection not registered is kept as
    :class:`Deferred` instead of refused, and checked by :func:`complete` once it is.
    """

    fields: Mapping[str, "Field | Section"]
    doc: str = ""
    required: bool = True
    deferred: Callable[[], bool] | None = None


@dataclass(frozen=True)
class Deferred:
    """A subsection of a ``deferred`` section that had no schema when its file was read.

    Attributes
    ----------
    node : yaml.Node
        The subsection's composed node (it keeps its line marks).
    path : str
        Its dotted key.
    """

    node: yaml.Node
    path: str


_YAML11_EXPONENT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _located(file: str, line: int, key: str) -> Callable[[str], ConfigError]:
    """A ConfigError factory for one value's place."""
    return lambda message: ConfigError(message, file, line, key)


def _scalar_kind(node: yaml.Node) -> str:
    tag = node.tag.rsplit(":", 1)[-1]
    return {"int": "int", "float": "float", "bool": "bool", "null": "null", "str": "str"}.get(tag, tag)


def _scalar_value(node: yaml.ScalarNode) -> Any:
    from avis.config.safe_read import Yaml12Loader  # the loader module imports ConfigError from here

    return Yaml12Loader(" ").construct_object(node)


def _check_number(value: float, spec: Field, err: Callable[[str], ConfigError]) -> None:
    if not math.isfinite(value):
        raise err(f"must be a finite number, got {value}")
    for bound, op, text in ((spec.gt, lambda a, b: a > b, ">"), (spec.ge, lambda a, b: a >= b, ">="),
                            (spec.lt, lambda a, b: a < b, "<"), (spec.le, lambda a, b: a <= b, "<=")):
        if bound is not None and not op(value, bound):
            raise err(f"must be {text} {bound}, got {value}")


def _leaf(node: yaml.Node, spec: Field, err: Callable[[str], ConfigError]) -> Any:
    if isinstance(node, yaml.ScalarNode) and _scalar_kind(node) == "null":
        if spec.nullable:
            return None
        raise err(f"needs a value of type {spec.kind}, got nothing (null)")
    if spec.kind in ("float_list", "str_list"):
        if not isinstance(node, yaml.SequenceNode):
            raise err(f"must be a list, got {_describe(node)}")
        if spec.length is not None and len(node.value) != spec.length:
            raise err(f"must have {spec.length} elements, got {len(node.value)}")
        elem = Field(kind=spec.kind.split("_")[0], gt=spec.gt, ge=spec.ge, lt=spec.lt, le=spec.le, choices=spec.choices)
        def element_err(i: int) -> Callable[[str], ConfigError]:
            return lambda m: err(f"element {i}: {m}")

        return [_leaf(n, elem, element_err(i)) for i, n in enumerate(node.value)]
    if not isinstance(node, yaml.ScalarNode):
        raise err(f"must be a single {spec.kind}, got {_describe(node)}")
    kind = _scalar_kind(node)
    try:
        value = _scalar_value(node)
    except (yaml.YAMLError, ValueError) as exc:  # e.g. a number too long to convert
        raise err(f"is not a usable value: {getattr(exc, 'problem', None) or type(exc).__name__}") from None
    if spec.kind == "float" and kind == "str" and _YAML11_EXPONENT.fullmatch(node.value.strip()):
        # PyYAML follows YAML 1.1, where "1e-4" (no dot) is text; YAML 1.2 and every person
        # reading the file take it as a number, so accept it as one.
        kind, value = "float", float(node.value)
    if spec.kind == "float":
        if kind not in ("int", "float"):
            raise err(f"must be a number, got {kind} {node.value!r}")
        value = float(value)
        _check_number(value, spec, err)
    elif spec.kind == "int":
        if kind != "int":
            raise err(f"must be an integer, got {kind} {node.value!r}")
        _check_number(float(value), spec, err)
    elif spec.kind == "bool":
        if kind != "bool":
            raise err(f"must be true or false, got {node.value!r}")
    elif spec.kind == "str":
        if kind != "str":
            raise err(f"must be text, got {kind} {node.value!r}")
    else:  # pragma: no cover - schema bug
        raise TypeError(f"unknown field kind {spec.kind}")
    if spec.choices is not None and value not in spec.choices:
        raise err(f"must be one of {', '.join(map(str, spec.choices))}, got {value!r}")
    return value


def _describe(node: yaml.Node) -> str:
    return {yaml.MappingNode: "a mapping", yaml.SequenceNode: "a list"}.get(type(node), f"{node.value!r}")


def _defaults(section: Section) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, spec in section.fields.items():
        if isinstance(spec, Section):
            if not spec.required:
                out[name] = _defaults(spec)
        elif not spec.required:
            out[name] = spec.default
    return out


def validate(node: yaml.Node, schema: Section, file: str, lines: dict[str, int], prefix: str = "") -> dict[str, Any]:
    """Validate a composed YAML mapping node against ``schema``.

    Parameters
    ----------
    node : yaml.Node
        The node of this section.
    schema : Section
    file : str
        File name for messages.
    lines : dict
        Filled with ``dotted.key -> 1-based line`` for every key seen.
    prefix : str
        Dotted path of this section.
    """
    # A missing key is reported at the line of its section's own key (where one would add it).
    here = lines.get(prefix, 1) if prefix else 1
    if not isinstance(node, yaml.MappingNode):
        raise ConfigError(f"must be a mapping of keys, got {_describe(node)}", file, here, prefix or None)
    out: dict[str, Any] = {}
    seen: set[str] = set()
    for knode, vnode in node.value:
        key = str(knode.value)
        path = f"{prefix}.{key}" if prefix else key
        line = knode.start_mark.line + 1
        if key in seen:
            raise ConfigError("appears twice", file, line, path)
        seen.add(key)
        lines[path] = line
        if key not in schema.fields and schema.deferred is not None and schema.deferred():
            out[key] = Deferred(vnode, path)
            continue
        if key not in schema.fields:
            known = ", ".join(sorted(schema.fields))
            raise ConfigError(f"unknown key (known here: {known})", file, line, path)
        spec = schema.fields[key]
        if isinstance(spec, Section):
            out[key] = validate(vnode, spec, file, lines, path)
        else:
            vline = vnode.start_mark.line + 1
            out[key] = _leaf(vnode, spec, _located(file, vline, path))
    for name, spec in schema.fields.items():
        if name in out:
            continue
        path = f"{prefix}.{name}" if prefix else name
        if spec.required:
            raise ConfigError("is missing" + (f" ({spec.doc})" if spec.doc else ""), file, here, path)
        out[name] = _defaults(spec) if isinstance(spec, Section) else spec.default
    return out


def complete(values: dict[str, Any], schema: Section, file: str, lines: dict[str, int], prefix: str) -> dict[str, Any]:
    """The values of a ``deferred`` section with every subsection checked against ``schema`` now.

    Subsections kept as :class:`Deferred` are validated (an unknown one is refused as
    :func:`validate` would have), registered subsections the file does not have get their
    defaults. ``values`` is not changed.

    Parameters
    ----------
    values : dict
        The section's values as :func:`validate` returned them.
    schema : Section
        The section's schema, its registered subsections complete.
    file : str
        File name for messages.
    lines : dict
        ``dotted.key -> line``, filled for the keys seen now.
    prefix : str
        Dotted path of the section (``controllers``).

    Returns
    -------
    dict
        Plain values of every registered subsection, defaults filled in.

    Raises
    ------
    ConfigError
        For an unknown subsection or a bad value in one, naming file, line and key.
    """
    out: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, Deferred):
            spec = schema.fields.get(key)
            if spec is None:
                known = ", ".join(sorted(schema.fields))
                raise ConfigError(f"unknown key (known here: {known})", file, lines.get(value.path), value.path)
            if isinstance(spec, Section):
                value = validate(value.node, spec, file, lines, value.path)
            else:
                value = _leaf(value.node, spec, _located(file, value.node.start_mark.line + 1, value.path))
        out[key] = value
    for name, spec in schema.fields.items():
        if name in out:
            continue
        if spec.required:
            raise ConfigError("is missing" + (f" ({spec.doc})" if spec.doc else ""), file, lines.get(prefix),
                              f"{prefix}.{name}")
        out[name] = _defaults(spec) if isinstance(spec, Section) else spec.default
    return out
