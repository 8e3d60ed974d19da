"""Parameter sets of the two flavours and the value store behind the parameter protocol.

Only a small, realistic set is emulated, but every parameter listed is read by the autopilot
code where its name says it matters (timeouts, speeds, failsafe actions, thresholds). PX4 puts
integer parameters on the wire bytewise (the int32 bits inside the float field); ArduPilot
casts them to float. MAVSDK and QGroundControl pick the encoding by autopilot type, so the
emulator must do the same.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

INT32 = 6  # MAV_PARAM_TYPE_INT32
REAL32 = 9  # MAV_PARAM_TYPE_REAL32


@dataclass(frozen=True)
class ParamDef:
    """Name, default value and MAVLink type of one parameter."""

    name: str
    default: float
    ptype: int


def _i(name: str, value: int) -> ParamDef:
    return ParamDef(name, float(value), INT32)


def _f(name: str, value: float) -> ParamDef:
    return ParamDef(name, float(value), REAL32)


PX4_PARAMS: tuple[ParamDef, ...] = (
    _i("MAV_SYS_ID", 1),
    _i("MAV_COMP_ID", 1),
    _f("COM_OF_LOSS_T", 1.0),  # s without offboard setpoints before the failsafe
    _i("COM_OBL_RC_ACT", 0),  # 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold
    _f("COM_DISARM_LAND", 2.0),  # s on the ground after landing before auto-disarm
    _f("COM_DISARM_PRELAND", 10.0),  # s armed on the ground without takeoff before disarm
    _i("NAV_DLL_ACT", 0),  # GCS data-link loss action: 0 disabled, 1 Hold, 2 Return, 3 Land
    _f("COM_DL_LOSS_T", 10.0),  # s without GCS heartbeat before the data-link loss action
    _f("MPC_XY_VEL_MAX", 12.0),
    _f("MPC_ACC_HOR", 3.0),  # m/s^2, horizontal acceleration in velocity control
    _f("MPC_XY_CRUISE", 5.0),
    _f("MPC_Z_VEL_MAX_UP", 3.0),
    _f("MPC_Z_VEL_MAX_DN", 1.5),
    _f("MPC_TKO_SPEED", 1.5),
    _f("MPC_LAND_SPEED", 0.7),
    _f("MPC_LAND_ALT2", 5.0),  # below this PX4 descends at MPC_LAND_SPEED (read by GCSs)
    _f("MIS_TAKEOFF_ALT", 2.5),
    _f("NAV_ACC_RAD", 2.0),  # m, mission waypoint acceptance radius
    _f("NAV_MC_ALT_RAD", 0.8),  # m, mission altitude acceptance
    _f("RTL_RETURN_ALT", 30.0),
    _f("RTL_DESCEND_ALT", 10.0),
    _f("BAT_LOW_THR", 0.15),  # fraction
    _f("BAT_CRIT_THR", 0.07),
    _f("BAT_EMERGEN_THR", 0.05),
    _i("COM_LOW_BAT_ACT", 0),  # 0 Warning, 2 Land, 3 Return at critical, land at emergency
)

ARDUPILOT_PARAMS: tuple[ParamDef, ...] = (
    _i("MAV_SYSID", 1),  # ArduPilot 4.7 name (was SYSID_THISMAV)
    _i("MAV_GCS_SYSID", 255),
    _f("GUID_TIMEOUT", 3.0),  # s a guided velocity setpoint is held before braking
    _f("WPNAV_SPEED", 1000.0),  # cm/s
    _f("WPNAV_ACCEL", 250.0),  # cm/s^2, horizontal acceleration (GUIDED velocity too)
    _f("WPNAV_SPEED_UP", 250.0),  # cm/s
    _f("WPNAV_SPEED_DN", 150.0),  # cm/s
    _f("WPNAV_RADIUS", 200.0),  # cm, waypoint acceptance radius
    _f("LAND_SPEED", 50.0),  # cm/s, final descent
    _f("RTL_ALT", 1500.0),  # cm
    _f("DISARM_DELAY", 10.0),  # s armed on the ground before auto-disarm
    _i("FS_GCS_ENABLE", 0),  # 0 disabled, 1 RTL, 5 Land
    _f("FS_GCS_TIMEOUT", 5.0),  # s without GCS heartbeat
    _f("BATT_CAPACITY", 5200.0),  # mAh
    _f("BATT_LOW_MAH", 0.0),  # remaining mAh that triggers BATT_FS_LOW_ACT; 0 disables
    _i("BATT_FS_LOW_ACT", 0),  # 0 warn only, 1 Land, 2 RTL
    _i("MAV1_RAW_SENS", 0),  # stream rates in Hz, set by REQUEST_DATA_STREAM
    _i("MAV1_EXT_STAT", 0),
    _i("MAV1_RC_CHAN", 0),
    _i("MAV1_RAW_CTRL", 0),
    _i("MAV1_POSITION", 0),
    _i("MAV1_EXTRA1", 0),
    _i("MAV1_EXTRA2", 0),
    _i("MAV1_EXTRA3", 0),
    _i("MAV1_PARAMS", 0),
)


def _float_bits_of_int(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def _int_of_float_bits(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", float(value)))[0]


class ParamStore:
    """Ordered parameter values of one vehicle plus their wire encoding."""

    def __init__(self, defs: tuple[ParamDef, ...], bytewise_ints: bool) -> None:
        self._defs = defs
        self._index = {d.name: i for i, d in enumerate(defs)}
        self._values = [d.default for d in defs]
        self.bytewise_ints = bytewise_ints

    def __len__(self) -> int:
        return len(self._defs)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> float:
        return self._values[self._index[name]]

    def set(self, name: str, value: float) -> None:
        """Set a parameter (integers are rounded); KeyError for an unknown name."""
        i = self._index[name]
        self._values[i] = float(round(value)) if self._defs[i].ptype == INT32 else float(value)

    def index_of(self, name: str) -> int:
        return self._index.get(name, -1)

    def entry(self, index: int) -> tuple[str, float, int]:
        """(name, wire value, type) of the parameter at ``index``."""
        d = self._defs[index]
        return d.name, self.to_wire(d.ptype, self._values[index]), d.ptype

    def to_wire(self, ptype: int, value: float) -> float:
        if ptype == INT32 and self.bytewise_ints:
            return _float_bits_of_int(int(value))
        return value

    def from_wire(self, name: str, wire_value: float, wire_type: int) -> float:
        """Decode a PARAM_SET value; the stored type decides, the sender's type is a hint."""
        ptype = self._defs[self._index[name]].ptype
        if ptype == INT32 and self.bytewise_ints and wire_type != REAL32:
            return float(_int_of_float_bits(wire_value))
        return float(wire_value)
