"""One conversion to plain JSON/YAML types, shared by every layer that writes reports.

Lives in the top-level ``avis`` package (not in runtime) because controllers, the simulator,
the tools and the command line all need it and may not import each other's layers.
"""
from __future__ import annotations

import math
import sys
from typing import Any


def to_jsonable(obj: Any) -> Any:
    """Plain types all the way down: mappings to str-keyed dicts, sequences and arrays to
    lists, numpy scalars to Python numbers, non-finite floats to None (JSON has no inf/NaN)."""
    # numpy is not imported here (``avis ctl`` writes JSON and starts without it): when it is
    # not loaded yet, nothing can be a numpy object.
    np = sys.modules.get("numpy")
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if np is not None and isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if np is not None and isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
