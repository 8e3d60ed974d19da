"""Multicopter point-mass model and battery model, vectorised over a fleet.

Shared by the emulator (each emulated autopilot feeds it velocity setpoints) and by the
offline simulator ``gcs.offline`` so that a MAVLink run and an offline run fly the same physics.
Frame: local ENU metres (x east, y north, z up). Velocity setpoints are tracked through a
first-order lag, then limited in acceleration and speed; the ground stops descent. A model
with a ``VelocityLoop`` instead flies an autopilot's own velocity controller against drag
(``swarm_base.vehicle_models``: PX4 under SIH reaches a step only over seconds).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class VehicleModel:
    """Physical limits and time constants of one multicopter type (defaults: a small quad)."""

    tau_xy_s: float = 0.25  # first-order lag of horizontal velocity tracking
    tau_z_s: float = 0.35  # first-order lag of vertical velocity tracking
    max_accel_xy_mps2: float = 4.0
    max_accel_z_mps2: float = 3.0
    max_speed_xy_mps: float = 12.0
    max_climb_mps: float = 3.0
    max_descent_mps: float = 1.5
    # battery: percent per second while airborne, plus percent per second per m/s of speed
    drain_hover_pct_s: float = 0.06
    drain_speed_pct_s_per_mps: float = 0.01
    # None: the first-order lag above; else the autopilot's velocity loop against drag
    loop: VelocityLoop | None = None


@dataclass(frozen=True)
class VelocityLoop:
    """A PID velocity controller flying against linear drag, per axis (horizontal as a vector).

    Why: PX4's multicopter velocity control (acc = P e + I + -D dv/dt, e = setpoint - velocity)
    under SIH's drag (-KDV/mass v) has a slow pole (about 1/7 s^-1 at stock gains): it reaches
    a step's first 60-80 % in a second and the rest only as the integrator builds up, and it
    lags as long when stopping. The demanded acceleration reaches the vehicle through a first-
    order lag (attitude and motors) and is limited by ``max_accel_xy_mps2`` / ``..._z_...`` of
    the model (the tilt and thrust limits). The integrator resets on the ground.
    """

    kp_xy: float  # 1/s
    ki_xy: float  # 1/s^2
    kd_xy: float  # dimensionless (acceleration feedback)
    kp_z: float
    ki_z: float
    kd_z: float
    drag_xy_per_s: float  # drag deceleration per m/s of airspeed (SIH: KDV / mass)
    drag_z_per_s: float
    tau_accel_xy_s: float  # lag of the achieved acceleration behind the demanded one
    tau_accel_z_s: float


class Fleet:
    """State of N point-mass multicopters; ``step`` advances them all at once."""

    def __init__(
        self,
        position: Array,
        battery_pct: Array | None = None,
        ground_z: Array | None = None,
        model: VehicleModel | None = None,
    ) -> None:
        self.model = model or VehicleModel()
        self.p = np.array(position, dtype=float).reshape(-1, 3).copy()
        n = self.p.shape[0]
        self.v = np.zeros((n, 3))
        self.v_cmd = np.zeros((n, 3))
        self.ground_z = (
            np.zeros(n) if ground_z is None else np.asarray(ground_z, dtype=float).copy()
        )
        self.battery = (
            np.full(n, 100.0) if battery_pct is None else np.asarray(battery_pct, float).copy()
        )
        self.motors_on = np.zeros(n, dtype=bool)
        # velocity-loop state (used only with a ``VelocityLoop``): integrator, thrust accel.
        self.v_int = np.zeros((n, 3))
        self.a_thrust = np.zeros((n, 3))
        self.a = np.zeros((n, 3))

    @property
    def n(self) -> int:
        return self.p.shape[0]

    @property
    def on_ground(self) -> NDArray[np.bool_]:
        """True where a vehicle touches the ground (within 2 cm) and is not climbing."""
        return (self.p[:, 2] - self.ground_z <= 0.02) & (self.v[:, 2] <= 1e-6)

    def set_velocity(self, v_cmd: Array, mask: NDArray[np.bool_] | None = None) -> None:
        """Set the velocity setpoint (ENU m/s) for all vehicles, or those in ``mask``."""
        if mask is None:
            self.v_cmd[:] = v_cmd
        else:
            self.v_cmd[mask] = np.asarray(v_cmd)[mask] if np.ndim(v_cmd) == 2 else v_cmd

    def step(self, dt: float) -> None:
        """Advance every vehicle by ``dt`` seconds."""
        m = self.model
        cmd = self.v_cmd.copy()
        cmd[~self.motors_on] = 0.0
        # speed limits on the setpoint
        h = np.hypot(cmd[:, 0], cmd[:, 1])
        scale = np.where(h > m.max_speed_xy_mps, m.max_speed_xy_mps / np.maximum(h, 1e-12), 1.0)
        cmd[:, :2] *= scale[:, None]
        cmd[:, 2] = np.clip(cmd[:, 2], -m.max_descent_mps, m.max_climb_mps)
        acc = self._lag_accel(cmd, dt) if m.loop is None else self._loop_accel(m.loop, cmd, dt)
        airborne = self.p[:, 2] - self.ground_z > 0.02
        self.v += acc * dt
        self.p += self.v * dt
        # ground contact: no sinking, no sliding
        below = self.p[:, 2] <= self.ground_z
        self.p[below, 2] = self.ground_z[below]
        self.v[below, 2] = np.maximum(self.v[below, 2], 0.0)
        grounded = below & (cmd[:, 2] <= 0.0)
        self.v[grounded] = 0.0
        if m.loop is not None:
            rest = grounded | ~self.motors_on
            self.v_int[rest] = 0.0
            self.a_thrust[rest] = 0.0
            self.a[rest] = 0.0
        # battery
        speed = np.linalg.norm(self.v, axis=1)
        drain = (m.drain_hover_pct_s + m.drain_speed_pct_s_per_mps * speed) * dt
        self.battery = np.maximum(
            0.0, self.battery - np.where(airborne | self.motors_on, drain, 0.0)
        )

    def _lag_accel(self, cmd: Array, dt: float) -> Array:
        """First-order lag -> desired acceleration, then acceleration limits (the default)."""
        m = self.model
        acc = np.empty_like(cmd)
        acc[:, :2] = (cmd[:, :2] - self.v[:, :2]) / max(m.tau_xy_s, dt)
        acc[:, 2] = (cmd[:, 2] - self.v[:, 2]) / max(m.tau_z_s, dt)
        ah = np.hypot(acc[:, 0], acc[:, 1])
        ascale = np.where(
            ah > m.max_accel_xy_mps2, m.max_accel_xy_mps2 / np.maximum(ah, 1e-12), 1.0
        )
        acc[:, :2] *= ascale[:, None]
        acc[:, 2] = np.clip(acc[:, 2], -m.max_accel_z_mps2, m.max_accel_z_mps2)
        return acc

    def _loop_accel(self, lp: VelocityLoop, cmd: Array, dt: float) -> Array:
        """The autopilot's PID demand, limited, through the thrust lag, minus drag."""
        m = self.model
        err = cmd - self.v
        kp = np.array([lp.kp_xy, lp.kp_xy, lp.kp_z])
        ki = np.array([lp.ki_xy, lp.ki_xy, lp.ki_z])
        kd = np.array([lp.kd_xy, lp.kd_xy, lp.kd_z])
        demand = kp * err + self.v_int - kd * self.a
        self.v_int += ki * err * dt
        h = np.hypot(demand[:, 0], demand[:, 1])
        scale = np.where(h > m.max_accel_xy_mps2, m.max_accel_xy_mps2 / np.maximum(h, 1e-12), 1.0)
        demand[:, :2] *= scale[:, None]
        demand[:, 2] = np.clip(demand[:, 2], -m.max_accel_z_mps2, m.max_accel_z_mps2)
        tau = np.maximum([lp.tau_accel_xy_s, lp.tau_accel_xy_s, lp.tau_accel_z_s], 1e-9)
        self.a_thrust += (demand - self.a_thrust) * (1.0 - np.exp(-dt / tau))
        drag = np.array([lp.drag_xy_per_s, lp.drag_xy_per_s, lp.drag_z_per_s])
        self.a = self.a_thrust - drag * self.v
        return self.a.copy()
