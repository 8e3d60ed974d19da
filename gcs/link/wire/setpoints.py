"""The messages a ground station streams on its own: setpoints and its heartbeat.

Both ``GroundStation`` and the swarm control loop send these, so they are built in one place.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

#: SET_POSITION_TARGET_LOCAL_NED type_mask: use vx, vy, vz only (ignore position,
#: acceleration, yaw and yaw rate).
VELOCITY_ONLY_TYPE_MASK = 3527
#: the same with the position target used too: position + velocity feed-forward (PX4's
#: position loop then holds the integrated target on its GPS-anchored position estimate)
POSITION_VELOCITY_TYPE_MASK = 3520



def setpoint_masks(
    p_ned: NDArray[np.floating] | None,
) -> tuple[int | NDArray[np.int64], NDArray[np.float64] | None]:
    """type_mask per row (position + velocity where the position is finite) and the positions
    to encode (0 where unused), for the vectorised encoder."""
    if p_ned is None:
        return VELOCITY_ONLY_TYPE_MASK, None
    p = np.asarray(p_ned, dtype=np.float64).reshape(-1, 3)
    # (N,): numpy's stubs allow a scalar for any axis
    with_position = cast(NDArray[np.bool_], np.isfinite(p).all(axis=1))
    mask = np.where(with_position, POSITION_VELOCITY_TYPE_MASK, VELOCITY_ONLY_TYPE_MASK)
    return mask.astype(np.int64), np.where(with_position[:, None], p, 0.0)


_SETPOINT = mavlink.MAVLink_set_position_target_local_ned_message
_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED


def velocity_setpoint(
    t_boot_ms: int, sysid: int, component: int, vn: float, ve: float, vd: float
) -> Any:
    """A velocity-only SET_POSITION_TARGET_LOCAL_NED (north/east/down m/s) for one vehicle."""
    return _SETPOINT(
        t_boot_ms,
        sysid,
        component,
        _LOCAL_NED,
        VELOCITY_ONLY_TYPE_MASK,
        0.0,
        0.0,
        0.0,
        vn,
        ve,
        vd,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )


def position_velocity_setpoint(
    t_boot_ms: int,
    sysid: int,
    component: int,
    p_ned: tuple[float, float, float],
    v_ned: tuple[float, float, float],
) -> Any:
    """A position + velocity SET_POSITION_TARGET_LOCAL_NED (the vehicle's local NED frame, m
    and m/s) for one vehicle."""
    return _SETPOINT(
        t_boot_ms, sysid, component, _LOCAL_NED, POSITION_VELOCITY_TYPE_MASK,
        *p_ned, *v_ned, 0.0, 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip


def gcs_heartbeat() -> Any:
    """The HEARTBEAT of an active ground station (MAV_TYPE_GCS, no autopilot)."""
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )
