"""Per-autopilot parameters the ground station reads or sets at bring-up.

Airframe limits: read from every vehicle (``ParamRead``); the tightest values over the swarm
cap the law's acceleration, braking and vertical speeds. Failsafes: set for the flight so a
vehicle that loses its ground station lands by itself, and restored afterwards.
"""

from __future__ import annotations

from collections.abc import Mapping

from gcs.link.registry import Flavour

#: (limit name, parameter, factor to SI) per autopilot.
LIMIT_PARAMS: dict[Flavour, tuple[tuple[str, str, float], ...]] = {
    Flavour.ARDUPILOT: (
        ("accel_mps2", "WPNAV_ACCEL", 0.01),  # cm/s^2; GUIDED velocity control uses it too
        ("speed_up_mps", "WPNAV_SPEED_UP", 0.01),
        ("speed_down_mps", "WPNAV_SPEED_DN", 0.01),
        ("land_speed_mps", "LAND_SPEED", 0.01),
    ),
    Flavour.PX4: (
        ("accel_mps2", "MPC_ACC_HOR", 1.0),
        ("speed_up_mps", "MPC_Z_VEL_MAX_UP", 1.0),
        ("speed_down_mps", "MPC_Z_VEL_MAX_DN", 1.0),
        ("land_speed_mps", "MPC_LAND_SPEED", 1.0),
    ),
}


#: The vehicle's own reaction to losing its ground station, set for the flight and restored
#: after it. A short gap holds it in place (the link may come back: the GCS then takes it
#: back); a lost ground station lands it where it is (in a swarm a return-to-launch would
#: cross the others' paths). PX4: offboard stream lost for COM_OF_LOSS_T -> COM_OBL_RC_ACT
#: 5 = Hold, GCS heartbeat lost for COM_DL_LOSS_T (10 s) -> NAV_DLL_ACT 3 = Land. ArduCopter:
#: GUIDED stops by itself 3 s after the last setpoint (GUID_TIMEOUT), GCS heartbeat lost for
#: FS_GCS_TIMEOUT (5 s) -> FS_GCS_ENABLE 5 = always Land.
FAILSAFE_PARAMS: dict[Flavour, dict[str, float]] = {
    Flavour.PX4: {"COM_OBL_RC_ACT": 5.0, "NAV_DLL_ACT": 3.0},
    Flavour.ARDUPILOT: {"FS_GCS_ENABLE": 5.0},
}


#: Autopilots that put integer parameters bytewise into PARAM_VALUE's float (PX4).
BYTEWISE_PARAMS = frozenset({Flavour.PX4})


def limit_param_names(flavour: Flavour) -> list[str]:
    """The parameters to read from a vehicle of this autopilot (none for others)."""
    return [param for _, param, _ in LIMIT_PARAMS.get(flavour, ())]


def limits_from_params(flavour: Flavour, values: Mapping[str, float]) -> dict[str, float]:
    """Limits in SI units from the parameters that were read (a missing or non-positive
    parameter is left out, so the class default stays for it)."""
    out: dict[str, float] = {}
    for limit, param, factor in LIMIT_PARAMS.get(flavour, ()):
        value = values.get(param)
        if value is not None and value > 0:
            out[limit] = value * factor
    return out
