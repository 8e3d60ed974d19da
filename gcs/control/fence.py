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
    lower, upper = fence_velocity_box(p, lo, hi, gain)
    return np.clip(v_cmd, lower, upper)


def fence_velocity_box(
    p: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64], gain: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The velocities (N, 3) low / high each vehicle may be given at ``p`` inside the fence
    (the separation filter keeps its corrections within them too)."""
    pp = np.where(np.isfinite(p), p, 0.0)
    return np.minimum(0.0, (lo - pp) * gain), np.maximum(0.0, (hi - pp) * gain)
