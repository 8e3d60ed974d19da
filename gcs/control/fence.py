"""The geofence as a velocity limit: part of the law, so offline and live runs agree."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def clamp_to_fence(
    p: NDArray[np.float64],
    v_cmd: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    gain: float,
) -> NDArray[np.float64]:
    """Slow every velocity toward a fence wall to ``gain`` x the distance left: no setpoint
    can carry a vehicle through the box [lo, hi]; motion away from a wall is untouched."""
    pp = np.where(np.isfinite(p), p, 0.0)
    upper = np.maximum(0.0, (hi - pp) * gain)
    lower = np.minimum(0.0, (lo - pp) * gain)
    return np.clip(v_cmd, lower, upper)
