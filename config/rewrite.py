"""Rewrite values in a payload or rig file, keeping everything else of it: comments, order,
layout, flow mappings, values on continued lines.

The file goes through ruamel.yaml's round trip (the library the YAML world uses for exactly
this), so a key is found by its place in the document, never by a regular expression over its
line: a value continued on the next line or written inside a flow mapping (``{k: 1, m: 2}``)
is rewritten like any other. Each changed value keeps its own comment and gains the old value
(``# updated k (was 6958; avis identify)``); a key the file did not have is added at the end
of its section with a comment that says who put it there.

New numbers are written with six significant digits and a mantissa dot (``1.0e-05``, not
``1e-05``), so YAML 1.1 readers such as PyYAML, which the loader uses, read them as numbers.
"""
from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Any, Mapping

from ruamel.yaml import YAML
from ruamel.yaml.comments import CommentedMap
from ruamel.yaml.error import YAMLError
from ruamel.yaml.tokens import CommentToken

from avis.config.schema import ConfigError


def format_value(value: float) -> str:
    """Six significant digits, with a mantissa dot so YAML 1.1 readers (PyYAML) see a number.

    Parameters
    ----------
    value : float
        The number (any unit: the key's name carries it).

    Returns
    -------
    str
        Its YAML text, e.g. ``7218.12`` or ``1.0e-05``.
    """
    text = f"{value:.6g}"
    if "e" in text and "." not in text.split("e")[0]:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


class _Number(float):
    """A float that dumps as :func:`format_value` writes it (ruamel would write its repr)."""


def _represent_number(representer: Any, data: _Number) -> Any:
    text = format_value(float(data))
    # "20000" is an int to YAML: tag it so, or ruamel would quote it as a tagged float string.
    tag = "int" if re.fullmatch(r"-?\d+", text) else "float"
    return representer.represent_scalar(f"tag:yaml.org,2002:{tag}", text)


def _yaml() -> YAML:
    yaml = YAML()  # round trip
    yaml.preserve_quotes = True
    yaml.width = 4096  # never fold a long line the file did not fold
    yaml.indent(mapping=2, sequence=4, offset=2)
    yaml.representer.add_representer(_Number, _represent_number)
    return yaml


_TOKEN = re.compile(r"\s*([^\s,#}\]][^,#}\]\n]*?)\s*(?=[,#}\]\n]|$)")


def _old_text(lines: list[str], node: CommentedMap, leaf: str) -> str:
    """The value's text as the file writes it (``6958``, ``1.0e-4``), from its position."""
    line, col = node.lc.value(leaf)
    m = _TOKEN.match(lines[line], col)
    return m.group(1) if m else str(node[leaf])


def _comment_token(node: CommentedMap, key: str) -> CommentToken | None:
    entry = node.ca.items.get(key)
    return entry[2] if entry is not None and len(entry) > 2 and entry[2] is not None else None


def _append_to_comment(node: CommentedMap, key: str, suffix: str, new: str) -> None:
    """Add ``suffix`` to the key's own end-of-line comment, or give it ``new`` as one.

    ruamel keeps the full-line comments that follow a key in the same token as the key's
    end-of-line comment (``"  # updated k\\n\\n# next section\\n"``): only its first line is
    the key's own comment."""
    tok = _comment_token(node, key)
    if tok is None or not tok.value.lstrip(" ").startswith("#"):
        if tok is not None:  # only the line's end and following lines (blank, a section comment): keep them
            tok.value = f"  # {new}" + tok.value
            return
        node.yaml_add_eol_comment(f"# {new}", key, column=0)
        tok = _comment_token(node, key)
        if tok is not None and not tok.value.startswith(" "):
            tok.value = "  " + tok.value.lstrip()
        return
    first, nl, rest = tok.value.partition("\n")
    tok.value = first.rstrip() + suffix + nl + rest


def _insert_at_end(node: CommentedMap, leaf: str, value: _Number, note: str) -> None:
    """A new key after the section's last one, the trailing comment lines moved below it."""
    keys = list(node.keys())
    last = keys[-1] if keys else None
    trailing = ""
    if last is not None:
        tok = _comment_token(node, last)
        if tok is not None:
            first, nl, rest = tok.value.partition("\n")
            if rest:  # lines after the last key's own comment belong after the new key
                tok.value = first + nl
                trailing = rest
    node[leaf] = value
    node.yaml_add_eol_comment(f"# {note}", leaf, column=0)
    tok = _comment_token(node, leaf)
    if tok is not None:
        tok.value = "  " + tok.value.strip() + "\n" + trailing


def rewrite_values(text: str, changes: Mapping[str, float], note: str, source: str = "<payload>",
                   tag: str = "avis identify") -> str:
    """The file's text with some values replaced, everything else kept.

    Parameters
    ----------
    text : str
        The payload or rig file as it is on disk.
    changes : mapping of str to float
        Dotted key (``section.key``, nested sections allowed) -> new value, in the key's unit.
    note : str
        A comment line put at the top of the file (what updated it, from what, when).
    source : str
        The file's name, for error messages.
    tag : str
        Who changes the values (in the comments it adds).

    Returns
    -------
    str
        The new file text.

    Raises
    ------
    ConfigError
        When the text is not YAML, or a key's section is missing or is not a mapping.
    """
    yaml = _yaml()
    try:
        doc = yaml.load(text)
    except YAMLError as exc:
        raise ConfigError(f"{source}: cannot read the file to rewrite it: {exc}") from None
    if not isinstance(doc, CommentedMap):
        raise ConfigError(f"{source}: the file is not a mapping of sections")
    lines = text.splitlines()
    for key, value in changes.items():
        *path, leaf = key.split(".")
        node: Any = doc
        block: tuple[CommentedMap, str] | None = None  # the innermost block-style key above the leaf
        for i, part in enumerate(path):
            parent = node
            node = node.get(part) if isinstance(node, CommentedMap) else None
            if not isinstance(node, CommentedMap):
                raise ConfigError(f"{source}: no section {'.'.join(path[:i + 1])!r} to put {leaf} into")
            if not parent.fa.flow_style():
                block = (parent, part)
        new = _Number(float(value))
        if leaf in node:
            was = _old_text(lines, node, leaf)
            node[leaf] = new
            if node.fa.flow_style() and block is not None:
                # A comment inside a flow mapping would break its line: say it on the block key's line.
                _append_to_comment(block[0], block[1], f" ({leaf} was {was}; {tag})", f"{tag} ({leaf} was {was})")
            else:
                _append_to_comment(node, leaf, f" (was {was}; {tag})", f"{tag} (was {was})")
        else:
            _insert_at_end(node, leaf, new, tag)
    out = io.StringIO()
    yaml.dump(doc, out)
    return f"# {note}\n" + out.getvalue()


def updated_payload_text(cfg: Any, changes: Mapping[str, float], note: str) -> str:
    """The text of a loaded payload or rig file (``cfg.path``) with ``changes`` rewritten.

    Parameters
    ----------
    cfg : PayloadConfig or RigConfig
        The loaded file; its ``path`` is read again.
    changes : mapping of str to float
        Dotted key -> new value (see :func:`rewrite_values`).
    note : str
        The comment line put at the top.

    Returns
    -------
    str
        The new file text.
    """
    path = Path(cfg.path)
    return rewrite_values(path.read_text(encoding="utf-8"), changes, note, source=str(path))
