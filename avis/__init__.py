"""avis: controller runtime for an active vibration isolation table (see README.md).

``avis.Client`` (a typed client of a running daemon, :mod:`avis.client`) is imported on first
use, so ``import avis`` stays cheap.
"""
from __future__ import annotations

from typing import Any

__all__ = ["Client", "Status", "DaemonError"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from avis import client

        return getattr(client, name)
    raise AttributeError(f"module 'avis' has no attribute {name!r}")
