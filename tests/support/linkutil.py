"""Real MAVLink bytes for sans-IO tests: pack as a vehicle would, parse as the GCS does."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink


class VehicleSide:
    """Packs messages with a vehicle's ids and parses them back with a GCS-side parser."""

    def __init__(self, sysid: int = 1, compid: int = 1) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def pack(self, msg: Any) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return buf

    def recv(self, msg: Any) -> Any:
        """``msg`` as the GCS would receive it (header with the vehicle's sysid/compid)."""
        out = self.parser.parse_buffer(self.pack(msg))
        assert out is not None and len(out) == 1
        return out[0]


def heartbeat(
    autopilot: int = mavlink.MAV_AUTOPILOT_PX4,
    mav_type: int = mavlink.MAV_TYPE_QUADROTOR,
    base_mode: int = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    custom_mode: int = 0,
) -> Any:
    return mavlink.MAVLink_heartbeat_message(
        mav_type, autopilot, base_mode, custom_mode, mavlink.MAV_STATE_STANDBY, 3
    )
