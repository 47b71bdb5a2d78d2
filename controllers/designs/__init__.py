"""The controller designs, one module each; every module here registers itself on import.

A module of this package declares one design for :mod:`avis.controllers.registry` (spec, payload
section schema, design function, checks, report, step object, label) and calls ``register``.
The package imports every module it holds (pkgutil), so adding a design is adding a file here.
"""
from __future__ import annotations

import importlib
import pkgutil

for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")
