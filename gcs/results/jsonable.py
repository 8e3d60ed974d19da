"""The one conversion of results to strict JSON, shared by the CLI, reports and run directories."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import PurePath
from typing import Any


def jsonable(value: Any) -> Any:
    """numpy scalars and arrays -> plain Python, paths -> strings, NaN and infinities -> null.

    Strict JSON has no NaN; a reader sees null as "unknown" (e.g. a drone that never arrived
    has no travel time)."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [jsonable(v) for v in value]
    if hasattr(value, "tolist"):  # numpy array or scalar
        return jsonable(value.tolist())
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
