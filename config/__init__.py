"""Payload configuration: one YAML file per payload (this folder), its schema and its loader.

``load_payload(path)`` validates a file and returns a :class:`PayloadConfig` whose ``table`` is
the plant at the payload's working point. Errors name the file, the line and the key.
"""
from avis.config.payload import PAYLOAD_SCHEMA, PayloadConfig, default_config_path, list_payloads, load_payload, parse_payload
from avis.config.rig import RIG_FORMAT, RigConfig, is_rig_file, load_rig, parse_rig
from avis.config.schema import ConfigError, Field, Section

__all__ = ["PAYLOAD_SCHEMA", "PayloadConfig", "default_config_path", "list_payloads", "load_payload",
           "parse_payload", "ConfigError", "Field", "Section", "RIG_FORMAT", "RigConfig", "is_rig_file", "load_rig",
           "parse_rig"]
