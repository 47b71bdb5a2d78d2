"""Loading and validating payload configuration files (one YAML file per payload)."""
from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from avis.plant import SpringLaw, StaticState, TableParameters, static_state

from avis.config.safe_read import Yaml12Loader, check_structure, read_bounded
from avis.errors import yaml_problem
from avis.config.schema import ConfigError, Field, Section, line_of, validate
from avis.config.schema_controllers import CONTROLLERS
from avis.config.schema_plant import ACTUATORS, GEOMETRY, MASS, SENSORS, SPRINGS
from avis.config.schema_runtime import RUNTIME, SIMULATION, SUPERVISOR

PAYLOAD_SCHEMA = Section(
    {
        "format": Field("str", "must be avis-payload/1", choices=("avis-payload/1",)),
        "payload": Field("str", "short name of the payload"),
        "description": Field("str", "free text", required=False, default=""),
        "geometry": GEOMETRY,
        "mass": MASS,
        "springs": SPRINGS,
        "actuators": ACTUATORS,
        "sensors": SENSORS,
        "controllers": CONTROLLERS,
        "runtime": RUNTIME,
        "supervisor": SUPERVISOR,
        "simulation": SIMULATION,
    }
)

CONFIG_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class PayloadConfig:
    """A validated payload file.

    Attributes
    ----------
    path : str
        Where it was read from.
    name : str
        The payload's name (``payload`` key).
    values : dict
        Every section's validated values, defaults filled in.
    lines : dict
        ``dotted.key -> line`` for the keys present in the file, for error messages.
    table : TableParameters
        The plant parameters at the payload's working point.
    spring_law : SpringLaw
    static : StaticState
        Static spring loads and deflections.
    text : str
        The file's text as read and validated (designs are made from it, never from a second
        read of ``path``).
    """

    path: str
    name: str
    values: dict[str, Any]
    lines: dict[str, int] = field(repr=False)
    table: TableParameters
    spring_law: SpringLaw
    static: StaticState = field(repr=False)
    text: str = field(default="", repr=False)

    def section(self, name: str) -> dict[str, Any]:
        """The validated values of one top-level section.

        Parameters
        ----------
        name : str
            A top-level key of :data:`PAYLOAD_SCHEMA` (``geometry``, ``controllers``, ...).

        Returns
        -------
        dict
            The section's values, defaults filled in; KeyError for a name the schema lacks.
        """
        return self.values[name]

    def where(self, key: str) -> str:
        """``file:line`` of a dotted key (or of its nearest parent that is in the file).

        Parameters
        ----------
        key : str
            Dotted key such as ``geometry.a_m``.

        Returns
        -------
        str
            ``path:line``, or ``path`` alone when neither the key nor a parent is in the file
            (a default filled in by the schema).
        """
        line = line_of(self.lines, key)
        return self.path if line is None else f"{self.path}:{line}"

    def error(self, key: str, message: str) -> ConfigError:
        """A ConfigError for a dotted key of this file, e.g. for checks across keys.

        Parameters
        ----------
        key : str
            Dotted key the message is about; its line (or its nearest parent's) is looked up.
        message : str
            What is wrong and what to do, without the file or the key (the error adds them).

        Returns
        -------
        ConfigError
            The error, for the caller to raise.
        """
        return ConfigError(message, self.path, line_of(self.lines, key), key)


def default_config_path() -> Path:
    """The embedded default payload, the seed's table after model updating."""
    return CONFIG_DIR / "default.yaml"


def list_payloads() -> list[Path]:
    """Payload files shipped in config/."""
    return sorted(p for p in CONFIG_DIR.glob("*.yaml"))


def load_payload(path: str | Path | None = None) -> PayloadConfig:
    """Read and validate a payload file.

    Parameters
    ----------
    path : str or Path, optional
        The YAML file; the embedded default when omitted.

    Raises
    ------
    ConfigError
        For unreadable files, anything but a regular file of at most
        :data:`~avis.config.safe_read.MAX_FILE_BYTES`, YAML syntax errors, YAML nested too deep,
        unknown, missing or mistyped keys and non-physical values, naming the file, the line
        and the key. Numbers follow YAML 1.2 (see avis.config.safe_read).
    """
    path = Path(path) if path is not None else default_config_path()
    name = str(path)
    data = read_bounded(path)  # one bounded read: regular files only, size and time limits
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"is not UTF-8 text ({exc.reason} at byte {exc.start})", name) from None
    return parse_payload(text, name)


def parse_payload(text: str, name: str = "<string>") -> PayloadConfig:
    """Validate payload YAML given as text (see :func:`load_payload`).

    Parameters
    ----------
    text : str
        The payload's YAML (``format: avis-payload/1``), already decoded; kept as ``text``.
    name : str
        Where the text came from (a path, or ``<string>``): errors name it and it becomes
        ``PayloadConfig.path``.

    Returns
    -------
    PayloadConfig
        The validated payload, its table at the working point and ``text`` kept.

    Raises
    ------
    ConfigError
        As :func:`load_payload`, for everything but reading the file.
    """
    check_structure(text, name)  # depth and size first: the composer recurses per level
    try:
        node = yaml.compose(text, Loader=Yaml12Loader)
    except yaml.MarkedYAMLError as exc:
        message, line = yaml_problem(exc)
        raise ConfigError(message, name, line) from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"is not valid YAML: {type(exc).__name__}", name) from None
    if node is None:
        raise ConfigError("is empty", name, 1)
    lines: dict[str, int] = {}
    values = validate(node, PAYLOAD_SCHEMA, name, lines)
    cfg_partial = PayloadConfig(name, values["payload"], values, lines, None, None, None)  # type: ignore[arg-type]
    table, law, static = _table_from(values, cfg_partial)
    return PayloadConfig(name, values["payload"], values, lines, table, law, static, text)


def _table_from(v: dict[str, Any], cfg: PayloadConfig) -> tuple[TableParameters, SpringLaw, StaticState]:
    g, m, s, a = v["geometry"], v["mass"], v["springs"], v["actuators"]
    # Cross-key physics that one key alone cannot check; each error names the key to fix.
    if not g["a_m"] < g["L1_m"] / 2:
        raise cfg.error("geometry.a_m", f"must be less than L1_m / 2 = {g['L1_m'] / 2} m, got {g['a_m']}")
    if not abs(m["com_x_m"]) < g["L1_m"] / 2:
        raise cfg.error("mass.com_x_m", f"puts the centre of mass outside the springs (|x| >= L1/2)")
    if not abs(m["com_y_m"]) < g["L2_m"] / 2:
        raise cfg.error("mass.com_y_m", f"puts the centre of mass outside the springs (|y| >= L2/2)")
    from avis.plant import STANDARD_GRAVITY_M_PER_S2

    if s["law"] == "logarithmic" and s["reference_load_N"] is None:
        raise cfg.error("springs.reference_load_N", "is required by the logarithmic law (the load where k applies)")
    ref = s["reference_load_N"] if s["reference_load_N"] is not None else m["mass_kg"] * STANDARD_GRAVITY_M_PER_S2 / 4
    if s["law"] == "constant" and s["slope_N_per_m"] != 0.0:
        raise cfg.error("springs.slope_N_per_m", "is only used by the logarithmic law; set springs.law: logarithmic")
    law = SpringLaw(law=s["law"], stiffness_N_per_m=s["stiffness_N_per_m"], reference_load_N=ref,
                    slope_N_per_m=s["slope_N_per_m"])
    base = TableParameters(
        L1_m=g["L1_m"], L2_m=g["L2_m"], a_m=g["a_m"], mass_kg=m["mass_kg"],
        inertia_xx_kgm2=m["inertia_xx_kgm2"], inertia_yy_kgm2=m["inertia_yy_kgm2"],
        spring_stiffness_N_per_m=s["stiffness_N_per_m"], actuator_stiffness_N_per_m=a["stiffness_N_per_m"],
        actuator_damping_Ns_per_m=a["damping_Ns_per_m"], com_x_m=m["com_x_m"], com_y_m=m["com_y_m"],
    )
    try:
        static = static_state(base, law)
    except ValueError as exc:
        raise cfg.error("springs", str(exc)) from None
    if (static.load_N <= 0).any():
        raise cfg.error("mass", f"leaves a spring without static load (loads {static.load_N.round(2)} N); the plate would lift off")
    return base.with_(spring_stiffness_N_per_m=tuple(static.stiffness_N_per_m)), law, static
