"""What each autopilot calls its airframe limits, so the law can be capped to the real ones.

At bring-up the ground station reads these parameters from every vehicle (``ParamRead``);
the tightest values over the swarm cap the law's acceleration, braking and vertical speeds.
"""

from __future__ import annotations

from collections.abc import Mapping

from gcs.link.vehicle import Flavour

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
