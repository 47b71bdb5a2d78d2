"""Reading a payload file once, bounded, and composing it as YAML 1.2 within limits.

A payload path may come from a client of the control socket, so neither the file nor its YAML
is trusted: the file must be a regular file (a FIFO or ``/dev/zero`` would block or never end),
at most :data:`MAX_FILE_BYTES` long, read within :data:`READ_TIMEOUT_S`; the YAML may nest at
most :data:`MAX_DEPTH` deep, hold at most :data:`MAX_EVENTS` parser events and no number longer
than :data:`MAX_NUMBER_CHARS`. The bytes read are the ones validated and the ones designed from
(the caller keeps them), so a file that changes between the check and the design cannot
swap one payload for another.

Numbers follow the YAML 1.2 core schema, which is what a person reading the file expects:
``19:30`` is text (YAML 1.1 read it as 1170), ``010`` is ten, ``1e-4`` is a number, and only
``true``/``false`` are booleans (not ``yes``/``on``).
"""
from __future__ import annotations

import errno
import os
import re
import time

import yaml

from avis.config.schema import ConfigError
from avis.errors import yaml_problem
from avis.files import NotRegularFile, open_regular_fd

#: Largest payload file [bytes]; the shipped ones are ~3 kB.
MAX_FILE_BYTES = 256 * 1024
#: Longest time a read of one payload file may take [s].
READ_TIMEOUT_S = 2.0
#: Deepest nesting of mappings and lists (a payload needs 4).
MAX_DEPTH = 16
#: Most YAML parser events in one file (a payload has a few hundred).
MAX_EVENTS = 20_000
#: Longest number, in characters (a float64 needs at most 24).
MAX_NUMBER_CHARS = 40

_CHUNK = 65536


def read_bounded(path: str | os.PathLike, max_bytes: int = MAX_FILE_BYTES, timeout_s: float = READ_TIMEOUT_S) -> bytes:
    """The bytes of a regular file, read once, refusing anything unbounded.

    Raises
    ------
    ConfigError
        When the path cannot be opened, is not a regular file, is larger than ``max_bytes``
        or cannot be read within ``timeout_s``. The message never contains the file's data.
    """
    name = os.fspath(path)
    try:
        fd = open_regular_fd(name, "a payload")
    except NotRegularFile as exc:
        raise ConfigError(exc.reason, name) from None
    try:
        st = os.fstat(fd)
        if st.st_size > max_bytes:
            raise ConfigError(f"is {st.st_size} bytes; a payload file may be at most {max_bytes} bytes", name)
        os.set_blocking(fd, False)  # a read that would wait counts against the timeout below
        deadline = time.monotonic() + timeout_s
        chunks: list[bytes] = []
        total = 0
        while True:
            if time.monotonic() > deadline:
                raise ConfigError(f"could not be read within {timeout_s:g} s", name)
            try:
                chunk = os.read(fd, _CHUNK)
            except BlockingIOError:
                time.sleep(0.001)
                continue
            except OSError as exc:
                if exc.errno == errno.EINTR:
                    continue
                raise ConfigError(f"cannot read file: {exc.strerror or exc}", name) from None
            if not chunk:
                return b"".join(chunks)
            total += len(chunk)
            if total > max_bytes:  # it grew while being read
                raise ConfigError(f"is more than {max_bytes} bytes; a payload file may be at most that", name)
            chunks.append(chunk)
    finally:
        os.close(fd)


class Yaml12Loader(yaml.SafeLoader):
    """PyYAML's safe loader with the YAML 1.2 core schema's implicit types instead of 1.1's."""


Yaml12Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag not in (
        "tag:yaml.org,2002:bool", "tag:yaml.org,2002:int", "tag:yaml.org,2002:float")]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_BOOL = re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$")
_INT = re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$")
_FLOAT = re.compile(r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?"
                    r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$")
Yaml12Loader.add_implicit_resolver("tag:yaml.org,2002:bool", _BOOL, list("tTfF"))
Yaml12Loader.add_implicit_resolver("tag:yaml.org,2002:int", _INT, list("-+0123456789"))
Yaml12Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT, list("-+0123456789."))


def _number_text(node: yaml.ScalarNode) -> str:
    text = str(node.value)
    if len(text) > MAX_NUMBER_CHARS:
        mark = node.start_mark
        raise yaml.constructor.ConstructorError(None, None, f"a number longer than {MAX_NUMBER_CHARS} characters",
                                                mark)
    return text


def _construct_bool(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> bool:
    return str(node.value).lower() == "true"


def _construct_int(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> int:
    text = _number_text(node)
    if text.startswith("0o"):
        return int(text[2:], 8)
    if text.startswith("0x"):
        return int(text[2:], 16)
    return int(text, 10)  # "010" is ten in YAML 1.2, not eight


def _construct_float(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> float:
    text = _number_text(node).lower()
    if text.endswith(".inf"):
        return float("-inf") if text.startswith("-") else float("inf")
    if text == ".nan":
        return float("nan")
    return float(text)


Yaml12Loader.add_constructor("tag:yaml.org,2002:bool", _construct_bool)
Yaml12Loader.add_constructor("tag:yaml.org,2002:int", _construct_int)
Yaml12Loader.add_constructor("tag:yaml.org,2002:float", _construct_float)


def check_structure(text: str, name: str) -> None:
    """Refuse YAML nested deeper than :data:`MAX_DEPTH` or longer than :data:`MAX_EVENTS` events.

    PyYAML's composer recurses once per level, so a deep document would end in a
    RecursionError (and seconds of CPU) before any schema check could refuse it; the parser
    is a state machine, so walking its events first is cheap and bounded.
    """
    depth = events = 0
    try:
        for event in yaml.parse(text, Loader=Yaml12Loader):
            events += 1
            if events > MAX_EVENTS:
                raise ConfigError(f"has more than {MAX_EVENTS} YAML elements", name, event.start_mark.line + 1)
            if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                depth += 1
                if depth > MAX_DEPTH:
                    raise ConfigError(f"nests deeper than {MAX_DEPTH} levels", name, event.start_mark.line + 1)
            elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                depth -= 1
    except yaml.MarkedYAMLError as exc:
        message, line = yaml_problem(exc)
        raise ConfigError(message, name, line) from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"is not valid YAML: {type(exc).__name__}", name) from None
