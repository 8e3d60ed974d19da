"""The physical side shared by all emulated vehicles: one Fleet, one vectorised guidance law.

Autopilots never step physics themselves; they only set per-vehicle guidance targets (hold a
position on some axes, follow a velocity on the others, speed limits). ``World.step`` turns
those targets into velocity setpoints for every vehicle with a handful of numpy operations and
advances the ``Fleet``, so the per-tick cost does not grow with Python work per vehicle.
Frame: one ENU frame (metres) anchored at ``ref``; each vehicle's home is a point in it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_vehicle_stub.estimate import EXACT_ESTIMATE, EstimateModel, EstimateNoise
from sim_vehicle_stub.geo import enu_to_geodetic, geodetic_to_enu
from swarm_base.dynamics import Fleet, VehicleModel

POSITION_GAIN_XY = 0.95  # 1/s, like PX4's MPC_XY_P
POSITION_GAIN_Z = 1.0  # 1/s


@dataclass(frozen=True)
class GeoRef:
    """Geodetic anchor of the emulator's ENU frame."""

    lat_deg: float
    lon_deg: float
    alt_m: float


class World:
    """Physics and guidance targets for N vehicles (index i = i-th vehicle of the emulator)."""

    def __init__(
        self,
        ref: GeoRef,
        homes_geodetic: NDArray[np.float64],
        battery_pct: NDArray[np.float64],
        heading_rad: NDArray[np.float64],
        model: VehicleModel | None = None,
        estimate: EstimateModel = EXACT_ESTIMATE,
        seed: int = 0,
    ) -> None:
        self.ref = ref
        h = np.asarray(homes_geodetic, dtype=float).reshape(-1, 3)
        self.home_enu = geodetic_to_enu(
            ref.lat_deg, ref.lon_deg, ref.alt_m, h[:, 0], h[:, 1], h[:, 2]
        )
        self.home_geodetic = h.copy()
        self.fleet = Fleet(
            self.home_enu.copy(), battery_pct=battery_pct, ground_z=self.home_enu[:, 2], model=model
        )
        n = self.fleet.n
        self.heading = np.asarray(heading_rad, dtype=float).copy()  # rad, clockwise from north
        self.hold_axis = np.ones((n, 3), dtype=bool)  # True: track p_target on that axis
        self.p_target = self.home_enu.copy()
        self.v_target = np.zeros((n, 3))
        self.max_xy = np.full(n, 5.0)
        self.max_up = np.full(n, 3.0)
        self.max_down = np.full(n, 1.5)
        self.time_s = 0.0
        self.steps = 0
        self._geo: tuple[NDArray, NDArray, NDArray] | None = None
        self._geo_step = -1
        # what the autopilots report (truth + estimate errors), see sim_vehicle_stub.estimate
        self.estimate = EstimateNoise(n, estimate, seed)
        # a steady error of each autopilot's velocity estimate (ENU m/s) that its velocity loop
        # tracks, as PX4 SIH's does: it reports v_true + bias and flies setpoint - bias, while
        # its position stays on the truth (anchored by GPS); zero unless a test sets it
        self.velocity_bias = np.zeros((n, 3))
        self._est_geo: tuple[NDArray, NDArray, NDArray] | None = None
        self._est_geo_step = -1

    @property
    def n(self) -> int:
        return self.fleet.n

    def velocity_commands(self) -> NDArray[np.float64]:
        """ENU velocity setpoints from the current targets (P position control + limits)."""
        p = self.fleet.p
        err = self.p_target - p
        v_hold = np.empty_like(err)
        v_hold[:, :2] = err[:, :2] * POSITION_GAIN_XY
        v_hold[:, 2] = err[:, 2] * POSITION_GAIN_Z
        # a held axis takes its target velocity as feed-forward (position + velocity setpoints)
        v = np.where(self.hold_axis, v_hold + self.v_target, self.v_target)
        speed = np.hypot(v[:, 0], v[:, 1])
        scale = np.minimum(1.0, self.max_xy / np.maximum(speed, 1e-9))
        v[:, :2] *= scale[:, None]
        v[:, 2] = np.clip(v[:, 2], -self.max_down, self.max_up)
        return v - self.velocity_bias

    def step(self, dt: float) -> None:
        """Advance every vehicle by ``dt`` simulated seconds."""
        self.fleet.set_velocity(self.velocity_commands())
        self.fleet.step(dt)
        self.estimate.step(dt)
        self.time_s += dt
        self.steps += 1

    def geodetic(self) -> tuple[NDArray, NDArray, NDArray]:
        """(lat_deg, lon_deg, alt_m AMSL) of every vehicle now."""
        r = self.ref
        return enu_to_geodetic(r.lat_deg, r.lon_deg, r.alt_m, self.fleet.p)

    def geodetic_cached(self) -> tuple[NDArray, NDArray, NDArray]:
        """``geodetic()`` computed at most once per physics step (telemetry reads it often)."""
        if self._geo_step != self.steps or self._geo is None:
            self._geo = self.geodetic()
            self._geo_step = self.steps
        return self._geo

    def estimated_geodetic_cached(self) -> tuple[NDArray, NDArray, NDArray]:
        """(lat, lon, alt AMSL) as the autopilots estimate them, once per physics step."""
        if not self.estimate.enabled:
            return self.geodetic_cached()
        if self._est_geo_step != self.steps or self._est_geo is None:
            if self.estimate.only_height:  # PX4's: latitude/longitude are the truth's
                lat, lon, alt = self.geodetic_cached()
                self._est_geo = (lat, lon, alt + self.estimate.p_offset[:, 2])
            else:
                r = self.ref
                p = self.fleet.p + self.estimate.p_offset
                self._est_geo = enu_to_geodetic(r.lat_deg, r.lon_deg, r.alt_m, p)
            self._est_geo_step = self.steps
        return self._est_geo

    def estimated_state(self, i: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(position, velocity) ENU of vehicle ``i`` as its autopilot reports them."""
        p, v = self.fleet.p[i], self.fleet.v[i] + self.velocity_bias[i]
        if not self.estimate.enabled:
            return p.copy(), v
        return p + self.estimate.p_offset[i], v + self.estimate.v_offset[i]

    def local_origin(self, i: int) -> NDArray[np.float64]:
        """Where vehicle ``i``'s local frame (LOCAL_POSITION_NED) starts, ENU in the world."""
        if not self.estimate.enabled:
            return self.home_enu[i]
        return self.home_enu[i] + self.estimate.local_origin[i]

    def target_of_local(self, i: int, d_enu: NDArray[np.float64]) -> NDArray[np.float64]:
        """Where (ENU, truth) vehicle ``i`` goes for a target given in its local frame (ENU
        offsets from the origin LOCAL_POSITION_NED counts from): its loop steers its own
        *estimate* to the target, so the truth ends up off by the estimate's error."""
        d = np.asarray(d_enu, dtype=np.float64).copy()
        d[2] += self.reported_home_alt(i) - self.home_geodetic[i, 2]
        p = self.home_enu[i] + d
        if self.estimate.enabled:
            p = p + self.estimate.local_origin[i] - self.estimate.p_offset[i]
        return p

    def reported_home_alt(self, i: int) -> float:
        """Home altitude AMSL as vehicle ``i`` reports it (HOME_POSITION, relative_alt)."""
        bias = self.estimate.home_alt_offset[i] if self.estimate.enabled else 0.0
        return float(self.home_geodetic[i, 2] + bias)

    def enu_of(self, lat_deg: float, lon_deg: float, alt_m: float) -> NDArray[np.float64]:
        """A geodetic point in the emulator's ENU frame."""
        r = self.ref
        return geodetic_to_enu(r.lat_deg, r.lon_deg, r.alt_m, lat_deg, lon_deg, alt_m)

    # --- per-vehicle target setters used by the autopilots -------------------------------

    def hold_position(self, i: int, p_enu: NDArray[np.float64] | None = None) -> None:
        """Hold ``p_enu`` (default: where the vehicle is now) on all axes."""
        self.p_target[i] = self.fleet.p[i] if p_enu is None else p_enu
        self.hold_axis[i] = True
        self.v_target[i] = 0.0

    def follow_velocity(self, i: int, v_enu: NDArray[np.float64]) -> None:
        self.v_target[i] = v_enu
        self.hold_axis[i] = False

    def set_axes(
        self,
        i: int,
        hold: NDArray[np.bool_],
        p_enu: NDArray[np.float64],
        v_enu: NDArray[np.float64],
    ) -> None:
        """Mixed setpoint: position on axes where ``hold`` is True (with ``v_enu`` there as
        feed-forward, as PX4's and ArduCopter's position loops take it), velocity elsewhere."""
        self.hold_axis[i] = hold
        self.p_target[i] = np.where(hold, p_enu, self.fleet.p[i])
        self.v_target[i] = v_enu

    def set_velocity(self, i: int, east: float, north: float, up: float) -> None:
        """Velocity on every axis (``set_axes`` with nothing held), without temporaries."""
        self.hold_axis[i] = False
        self.p_target[i] = self.fleet.p[i]
        self.v_target[i] = (east, north, up)

    def set_limits(self, i: int, xy: float, up: float, down: float) -> None:
        self.max_xy[i] = xy
        self.max_up[i] = up
        self.max_down[i] = down
