"""Planned-route following: along-track at cruise speed plus a pull back onto the route line.

This is the paper's "flight path modification": after an avoidance a drone does not just
resume toward its target, it returns to the pre-planned route. Progress along the route (the
current waypoint) is state kept here, vectorised over all vehicles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gcs.control.config import LawConfig
from gcs.control.flocking import row_norm

Array = NDArray[np.float64]


@dataclass
class Nav:
    """What the route asks of each vehicle this tick."""

    v_nav: Array  # (N, 3) velocity along and back onto the route
    heading: Array  # (N, 3) unit vector of the current route segment
    foot: Array  # (N, 3) closest point of the current segment (route altitude = foot z)
    d_target: Array  # (N,) straight distance to the final target


def arrival_points(targets: Array, cfg: LawConfig) -> Array:
    """Where each drone counts as arrived (N, 3): its target, or for a target on the ground
    (below ``alt_min``) the point ``target_clearance`` above it, where the law holds it.

    Why: measured to a ground target the arrival test would turn on the height error of the
    hover (GPS/baro, +-0.3 m): with a clearance near the arrival radius a drone passing over
    its target at hover height may or may not count as arrived, and circle back if not."""
    pts = np.array(targets, dtype=float).reshape(-1, 3)
    ground = pts[:, 2] < cfg.alt_min
    pts[ground, 2] += cfg.target_clearance
    return pts


class RouteTracker:
    """Routes of N vehicles (each start first, target last) and their current waypoint."""

    def __init__(self, waypoints: list[Array], cruise_speed: Array) -> None:
        n = len(waypoints)
        if n == 0:
            raise ValueError("RouteTracker needs at least one vehicle")
        lens = [np.asarray(w, float).reshape(-1, 3).shape[0] for w in waypoints]
        if min(lens) < 2:
            raise ValueError("every route needs a start and at least one waypoint")
        kmax = max(lens)
        self.w = np.zeros((n, kmax, 3))
        for i, w in enumerate(waypoints):
            arr = np.asarray(w, float).reshape(-1, 3)
            self.w[i, : arr.shape[0]] = arr
            self.w[i, arr.shape[0] :] = arr[-1]
        self.last = np.asarray(lens, dtype=np.intp) - 1  # index of the target waypoint
        self.k = np.ones(n, dtype=np.intp)  # index of the waypoint being flown to
        self.cruise = np.asarray(cruise_speed, float).reshape(n).copy()
        self.arrived = np.zeros(n, dtype=bool)
        self._rows = np.arange(n)

    @property
    def target(self) -> Array:
        return self.w[self._rows, self.last]

    def _segment(self) -> tuple[Array, Array]:
        return self.w[self._rows, self.k - 1], self.w[self._rows, self.k]

    def update(self, p: Array, cfg: LawConfig, valid: NDArray[np.bool_]) -> Nav:
        """Advance waypoints, latch arrivals and return the route velocity for positions p."""
        # pass intermediate waypoints that are reached or already behind the vehicle
        for _ in range(self.w.shape[1] if (self.k < self.last).any() else 0):
            a, b = self._segment()
            seg = b - a
            length = row_norm(seg)
            along = np.einsum("ij,ij->i", p - a, seg) / np.maximum(length, 1e-12)
            near = row_norm(p - b) < cfg.waypoint_radius
            step = valid & (self.k < self.last) & (near | (along >= length))
            if not step.any():
                break
            self.k[step] += 1
        target = self.target
        d_target = row_norm(p - target)
        d_arrive = row_norm(p - arrival_points(target, cfg))
        self.arrived |= valid & (d_arrive <= cfg.arrival_radius)

        a, b = self._segment()
        seg = b - a
        length = row_norm(seg)
        heading = seg / np.maximum(length, 1e-12)[:, None]
        along = np.einsum("ij,ij->i", p - a, heading)
        foot = a + np.clip(along, 0.0, length)[:, None] * heading
        # brake before the final target only; intermediate waypoints are flown through
        remaining = np.maximum(length - along, 0.0)
        final = self.k == self.last
        speed = np.where(
            final,
            np.minimum(self.cruise, np.sqrt(2.0 * cfg.brake_accel * remaining)),
            self.cruise,
        )
        back = -cfg.cross_track_gain * (p - foot)
        back_norm = row_norm(back)
        cap = np.where(back_norm > self.cruise, self.cruise / np.maximum(back_norm, 1e-12), 1.0)
        v_nav = speed[:, None] * heading + back * cap[:, None]
        # ... and brake the pull back onto the route too on the final leg: a drone pushed off
        # its route (a late yield, up or aside) must not rush the target at cruise speed and
        # pass it; nothing of the route's velocity may exceed what stops at the arrival point
        stop = np.sqrt(2.0 * cfg.brake_accel * d_arrive)
        nav_speed = row_norm(v_nav)
        fast = final & (nav_speed > stop)
        v_nav[fast] *= (stop[fast] / nav_speed[fast])[:, None]
        return Nav(v_nav=v_nav, heading=heading, foot=foot, d_target=d_target)
