"""Loading and validating rig configuration files (``avis-rig/1``, :mod:`avis.config.schema_rig`).

:func:`load_rig` returns a :class:`RigConfig` with the validated values of the rig's section
(``rig.section``); :func:`avis.tools.identification.rigs.rig_from_config` turns them into the
nominal rig model (config/ imports nothing of the tools). :func:`is_rig_file` tells a rig file
from a payload file by its ``format`` key, so the commands can dispatch on the kind.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from avis.config.schema import ConfigError, line_of, validate
from avis.config.schema_rig import RIG_KINDS, RIG_SCHEMA

RIG_FORMAT = "avis-rig/1"


@dataclass(frozen=True)
class RigConfig:
    """A validated rig file.

    Attributes
    ----------
    path, name, kind : str
    values : dict
        Validated values, defaults filled in.
    lines : dict
        ``dotted.key -> line`` for the keys present in the file.
    input_column, output_column : str
    base_column : str or None
    fit : tuple of str
        Parameters the data update.
    reference_column : str or None
        A stage's position reference (the instrument of its closed-loop fit), None otherwise.
    """

    path: str
    name: str
    kind: str
    values: dict[str, Any] = field(repr=False)
    lines: dict[str, int] = field(repr=False)
    input_column: str
    output_column: str
    base_column: str | None
    fit: tuple[str, ...]
    reference_column: str | None = None

    @property
    def section(self) -> dict[str, Any]:
        """The validated values of the rig's own section (``single_mount``, ``actuator`` or ``stage``)."""
        return self.values[self.kind]

    @property
    def input(self) -> str:
        """The rig's input signal: the single mount's ``input`` key, ``voltage`` for an actuator."""
        if self.kind == "stage":
            return "force"
        return self.values["single_mount"]["input"] if self.kind == "single_mount" else "voltage"

    @property
    def output(self) -> str:
        """The rig's output signal: the single mount's ``output`` key, ``force`` for an actuator."""
        if self.kind == "stage":
            return "disp"
        return self.values["single_mount"]["output"] if self.kind == "single_mount" else "force"

    def error(self, key: str, message: str) -> ConfigError:
        """A ConfigError naming this rig file, the line of ``key`` and the key.

        Used by :func:`parse_rig` for checks across keys (which fit parameters the data can
        identify), like :meth:`avis.config.PayloadConfig.error` for payloads.

        Parameters
        ----------
        key : str
            Dotted key to blame, e.g. ``single_mount.fit``; the line is the key's or, for a
            key left at its default, its nearest parent's (:func:`~avis.config.schema.line_of`).
        message : str
            The complaint and the fix; the error prefixes file, line and key.

        Returns
        -------
        ConfigError
            Not raised here: the caller raises it.
        """
        return ConfigError(message, self.path, line_of(self.lines, key), key)


def is_rig_file(path: str | Path | None) -> bool:
    """True when ``path`` is a YAML file whose ``format`` is avis-rig/1 (never raises).

    Parameters
    ----------
    path : str, Path or None
        The file to look at; None, an unreadable file or invalid YAML give False.

    Returns
    -------
    bool
        Whether the commands should treat the file as a rig file rather than a payload.
    """
    if path is None:
        return False
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False
    return isinstance(data, dict) and data.get("format") == RIG_FORMAT


def load_rig(path: str | Path) -> RigConfig:
    """Read and validate a rig file; :class:`ConfigError` names file, line and key.

    Parameters
    ----------
    path : str or Path
        The ``avis-rig/1`` YAML file.

    Returns
    -------
    RigConfig
        The validated rig.

    Raises
    ------
    ConfigError
        For an unreadable or non-UTF-8 file and everything :func:`parse_rig` refuses.
    """
    name = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read file: {exc.strerror or exc}", name) from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"is not UTF-8 text ({exc.reason} at byte {exc.start})", name) from None
    return parse_rig(text, name)


def parse_rig(text: str, name: str = "<string>") -> RigConfig:
    """Validate rig YAML given as text (see :func:`load_rig`).

    Parameters
    ----------
    text : str
        The rig's YAML (``format: avis-rig/1``, one rig ``kind`` per file).
    name : str
        Its file name, for the errors and ``RigConfig.path``.

    Returns
    -------
    RigConfig
        The validated rig, signal columns resolved from ``signals`` or the rig's defaults.

    Raises
    ------
    ConfigError
        For YAML errors, schema violations, a section of the other rig kind, and fit
        parameters the data cannot identify.
    """
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        line = exc.problem_mark.line + 1 if exc.problem_mark is not None else None
        raise ConfigError(f"is not valid YAML: {exc.problem}", name, line) from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"is not valid YAML: {exc}", name) from None
    if node is None:
        raise ConfigError("is empty", name, 1)
    if isinstance(node, yaml.MappingNode):
        # One rig per file: a section of the other kind is refused before its own keys are checked.
        top = {str(k.value): (k.start_mark.line + 1, v) for k, v in node.value}
        kind_node = top.get("kind", (None, None))[1]
        declared = kind_node.value if isinstance(kind_node, yaml.ScalarNode) else None
        for other in RIG_KINDS:
            if other in top and declared in RIG_KINDS and other != declared:
                raise ConfigError(f"does not belong to a rig of kind {declared}; remove it or change 'kind'", name,
                                  top[other][0], other)
    lines: dict[str, int] = {}
    v = validate(node, RIG_SCHEMA, name, lines)
    kind = v["kind"]
    partial = RigConfig(name, v["rig"], kind, v, lines, "", "", None, ())
    section = v[kind]
    if f"{kind}" not in lines:
        raise partial.error("kind", f"is {kind}, so the file needs a '{kind}:' section with the rig's parameters")
    fit = tuple(section["fit"])
    if len(set(fit)) != len(fit):
        raise partial.error(f"{kind}.fit", "names a parameter twice")
    sig = v["signals"]
    if kind == "single_mount":
        s = section
        if "k" in fit and "ka" in fit:
            raise partial.error(f"{kind}.fit", "k and ka act in parallel on one mount: only k + ka is "
                                "identifiable; fit one of them")
        if s["input"] == "force" and "m" in fit and "gain" in fit:
            raise partial.error(f"{kind}.fit", "with force input only gain / m, k / m and Da / m are in the "
                                "data; fix m (weigh it, or 1 in normalised units) or the gain")
        if s["spring_stiffness_N_per_m"] + s["actuator_stiffness_N_per_m"] <= 0:
            raise partial.error(f"{kind}.spring_stiffness_N_per_m", "k + ka must be positive (a mount holds "
                                "the mass; a guided mass without a spring is 'kind: stage')")
        output = sig["output"] or ("x1" if s["output"] == "disp" else "y1")
        base = sig["base"] or ("b1" if s["input"] == "base_accel" else None)
    elif kind == "stage":
        if "m" in fit and "gain" in fit:
            raise partial.error(f"{kind}.fit", "under force input only gain / m and D / m are in the data (m x'' "
                                "+ D x' = g u): fix m (weigh it) or the gain (the amplifier's and motor's "
                                "force per unit)")
        output = sig["output"] or "x1"
        base = None
    else:
        if {"ma", "ka", "da"} <= set(fit):
            raise partial.error(f"{kind}.fit", "F/U depends on ka/ma and da/ma only (eq. 31): weigh ma")
        if "C2" in fit and "R" in fit:
            raise partial.error(f"{kind}.fit", "C2 and R enter as C2/R: measure R and fit C2")
        output = sig["output"] or "y1"
        base = sig["base"]
    if not fit:
        raise partial.error(f"{kind}.fit", "names no parameter to update")
    reference = sig["reference"] or ("r1" if kind == "stage" and "kp_unit_per_m" in section["controller"]
                                     else None)
    if reference is not None and kind != "stage":
        raise partial.error("signals.reference", "a reference column belongs to a stage (kind: stage)")
    return RigConfig(name, v["rig"], kind, v, lines, sig["input"], output, base, fit, reference)
