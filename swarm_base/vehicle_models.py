"""Named vehicle models: the default point mass and autopilots' measured velocity tracking.

Why: the offline simulator and the emulator fly one ``VehicleModel``; a real autopilot's own
velocity controller decides how quickly a commanded velocity is reached, and so how long a
flight takes. A profile makes ``gcs simulate`` predict one autopilot's flight times.

How each was measured: ``benchmarks/step_response.py --autopilot A`` (one SITL instance,
velocity-only SET_POSITION_TARGET_LOCAL_NED at 20 Hz as ``gcs fly`` sends, steps of +-0.5,
+-1, +-2.35, +-3 m/s north and +-0.5, +-1 m/s vertical, each held 8 s then 8 s at zero,
LOCAL_POSITION_NED at 50 Hz), then ``benchmarks/fit_vehicle_model.py RECORDING --profile P``
(Nelder-Mead on the RMS velocity error of a replay of the same setpoints).
"""

from __future__ import annotations

import math

import numpy as np

from swarm_base.dynamics import Fleet, VehicleModel, VelocityLoop

G = 9.80665

#: PX4 1.15 SITL, SIH airframe 10040 (sihsim_quadx), stock parameters, in OFFBOARD.
#: Gains are PX4's own (read with PARAM_REQUEST_READ): MPC_XY_VEL_P_ACC 1.8, _I_ACC 0.4,
#: _D_ACC 0.2; MPC_Z_VEL_P_ACC 4, _I_ACC 2, _D_ACC 0. Fitted with those gains held: horizontal
#: drag 1.00 /s (SIH_KDV 1.0 N s/m over SIH_MASS 1.0 kg: the fit finds SIH's own constant) and
#: thrust lag 0.18 s. RMS velocity error on the commanded (north) axis, 9416 samples at 50 Hz:
#: 0.051 m/s, max 0.27 (every gain free: 0.048; the point-mass default: 0.309, max 1.1 m/s).
#: Vertical: drag 1.08 /s, lag 0.10 s, RMS 0.050 m/s (point mass 0.053: PX4's stiffer z loop
#: is close to it). Not modelled: the uncommanded (east) axis wanders by up to 0.35 m/s
#: (RMS 0.08) in PX4's estimate while the north steps fly; both models see zero there.
#: Tilt limit MPC_TILTMAX_AIR 45 deg -> g tan 45; MPC_ACC_UP_MAX 4 m/s^2; speed limits
#: MPC_XY_VEL_MAX 12, MPC_Z_VEL_MAX_UP 3, MPC_Z_VEL_MAX_DN 1.5 m/s (the default's values).
PX4_SIH = VehicleModel(
    max_accel_xy_mps2=G * math.tan(math.radians(45.0)),
    max_accel_z_mps2=4.0,
    loop=VelocityLoop(
        kp_xy=1.8,
        ki_xy=0.4,
        kd_xy=0.2,
        kp_z=4.0,
        ki_z=2.0,
        kd_z=0.0,
        drag_xy_per_s=1.0,
        drag_z_per_s=1.08,
        tau_accel_xy_s=0.18,
        tau_accel_z_s=0.10,
    ),
)

MODELS: dict[str, VehicleModel] = {
    "point-mass": VehicleModel(),
    "px4-sih": PX4_SIH,
}
MODEL_NAMES: tuple[str, ...] = tuple(MODELS)


def vehicle_model(name: str) -> VehicleModel:
    """The named model; a ValueError names the known ones."""
    try:
        return MODELS[name]
    except KeyError:
        known = ", ".join(MODEL_NAMES)
        raise ValueError(f"unknown vehicle model {name!r}; known: {known}") from None


def replay_setpoints(
    commands: np.ndarray, t_out: np.ndarray, v0: np.ndarray, model: VehicleModel, dt: float = 0.005
) -> np.ndarray:
    """Fly recorded setpoints through a one-vehicle ``Fleet`` (well above the ground).

    ``commands``: rows (t, vx, vy, vz) ENU, each held until the next; ``t_out``: sorted sample
    times from ``commands[0, 0]`` on; ``v0``: the velocity at ``t_out[0]``. Returns the model's
    velocity (len(t_out), 3) at those times, for comparing a profile with a recording."""
    fleet = Fleet(np.array([[0.0, 0.0, 1000.0]]), model=model)
    fleet.motors_on[:] = True
    fleet.v[0] = v0
    out = np.empty((len(t_out), 3))
    t, ci, oi = float(t_out[0]), 0, 0
    while oi < len(t_out):
        while ci < len(commands) and commands[ci, 0] <= t + 1e-9:
            fleet.set_velocity(commands[ci, 1:][None, :])
            ci += 1
        while oi < len(t_out) and t_out[oi] <= t + 1e-9:
            out[oi] = fleet.v[0]
            oi += 1
        fleet.step(dt)
        t += dt
    return out
