"""Plain JSON data from the project's objects, the one copy vip3d and simscenes use.

    json.dumps(jsonable(report, nan=None))   # NaN written as null
"""
from __future__ import annotations

import dataclasses
import enum
import math
from pathlib import Path

import numpy as np

_KEEP = object()  # ``nan``'s default: a NaN stays a float (json.dumps(..., allow_nan=False) then refuses it)


def jsonable(obj, nan=_KEEP):
    """``obj`` with dataclasses and dicts as dicts (keys as ``str(key)``), tuples and arrays as lists, enums
    as their values, numpy scalars as Python numbers and paths as strings, recursively; with ``nan``
    given, every NaN float becomes ``nan`` (e.g. None). Anything else is returned as it is."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name), nan) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return jsonable(obj.value, nan)
    if isinstance(obj, dict):
        return {str(k): jsonable(v, nan) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, nan) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist(), nan)
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if nan is not _KEEP and isinstance(obj, float) and math.isnan(obj):
        return nan
    return obj
