"""Multicopter point-mass model and battery model, vectorised over a fleet.

Shared by the emulator (each emulated autopilot feeds it velocity setpoints) and by the
offline simulator ``gcs.offline`` so that a MAVLink run and an offline run fly the same physics.
Frame: local ENU metres (x east, y north, z up). Velocity setpoints are tracked through a
first-order lag, then limited in acceleration and speed; the ground stops descent.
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
        # first-order lag -> desired acceleration, then acceleration limits
        acc = np.empty_like(cmd)
        acc[:, :2] = (cmd[:, :2] - self.v[:, :2]) / max(m.tau_xy_s, dt)
        acc[:, 2] = (cmd[:, 2] - self.v[:, 2]) / max(m.tau_z_s, dt)
        ah = np.hypot(acc[:, 0], acc[:, 1])
        ascale = np.where(
            ah > m.max_accel_xy_mps2, m.max_accel_xy_mps2 / np.maximum(ah, 1e-12), 1.0
        )
        acc[:, :2] *= ascale[:, None]
        acc[:, 2] = np.clip(acc[:, 2], -m.max_accel_z_mps2, m.max_accel_z_mps2)
        airborne = self.p[:, 2] - self.ground_z > 0.02
        self.v += acc * dt
        self.p += self.v * dt
        # ground contact: no sinking, no sliding
        below = self.p[:, 2] <= self.ground_z
        self.p[below, 2] = self.ground_z[below]
        self.v[below, 2] = np.maximum(self.v[below, 2], 0.0)
        grounded = below & (cmd[:, 2] <= 0.0)
        self.v[grounded] = 0.0
        # battery
        speed = np.linalg.norm(self.v, axis=1)
        drain = (m.drain_hover_pct_s + m.drain_speed_pct_s_per_mps * speed) * dt
        self.battery = np.maximum(
            0.0, self.battery - np.where(airborne | self.motors_on, drain, 0.0)
        )
