"""Stage kinds a mode may chain after its feedback design; every module here registers one.

A module declares one :class:`avis.runtime.modes.StageKind` (suffix of its modes, the designs it
composes with, how a bundle builds it) and calls ``register_stage``; the package imports every
module it holds (pkgutil), so a new stage kind is a new file here.
"""
from __future__ import annotations

import importlib
import pkgutil

for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")
