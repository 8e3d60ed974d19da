"""Position targets for position + velocity setpoints (pure numpy, no I/O).

PX4's offboard velocity control tracks the vehicle's own velocity *estimate*; SIH's (and a real
EKF's) drifts 0.1-0.6 m/s from what its GPS-anchored positions show, so a velocity-only stream
flies that much too fast or too slow. ArduCopter's GUIDED does not have the problem because it
integrates each velocity setpoint into a position target held on its position. This does the
same for an autopilot that does not: each vehicle's target is the law's velocity integrated in
the vehicle's own local NED frame (LOCAL_POSITION_NED's), sent with that velocity as
feed-forward, so the autopilot's position loop removes the estimate's bias itself.

What is integrated is the law's velocity through the first-order tracking lag the law plans
with (``LawConfig.tracking_tau_s``): the target is where a vehicle that tracks the law as
planned would be, and the law's own velocity is the feed-forward, so such a vehicle sits
exactly on its target and the position term only takes out what differs (an estimate's bias,
a slower velocity loop). Measured in the emulator on the paper scenario: within 1.5 % of `gcs
simulate` per drone; integrating the unlagged velocity instead had vehicles catch up on their
own lag and arrive up to 6 % early, and lagging the feed-forward too up to 9 % (classic).

Bounds: a target leads its vehicle by at most ``rest_lead_xy_m`` (``rest_lead_z_m``
vertically) plus ``lead_time_s`` of its own speed, and never more than ``max_lead_xy_m`` /
``max_lead_z_m``: PX4's position gain of ~1 /s adds at most that many m/s to the feed-forward,
and only while the vehicle is behind its plan. The rest lead is what holds a biased vehicle
(0.6 m/s of bias needs 0.63 m at PX4's gain); the speed part lets a slow velocity loop (PX4
under SIH lags a 3 m/s cruise by ~1 m) keep to the plan, and shrinks as the law slows the
vehicle, so a braking vehicle is not pulled on into what it brakes for. A target is anchored
on the vehicle when it starts or restarts being sent, and moved with the estimate when the
estimate jumps (an estimator reset).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs.frames import enu_to_ned

#: how far a target may lead a vehicle at rest, horizontally and vertically (m) ...
REST_LEAD_XY_M = 0.5
REST_LEAD_Z_M = 0.5
#: ... plus this many seconds of its speed ...
LEAD_TIME_S = 0.5
#: ... and never more than this (m)
MAX_LEAD_XY_M = 2.0
MAX_LEAD_Z_M = 1.0
#: a local position that moved this much more than its velocity explains is a reset (m)
RESET_JUMP_M = 1.0
#: the vehicle's clock rate against ours is measured over windows of this length (s) ...
RATE_WINDOW_S = 2.0
#: ... smoothed, and held within these bounds (a simulator may run slow; a real one at 1)
RATE_SMOOTHING = 0.3
RATE_BOUNDS = (0.5, 1.5)


class PositionTargets:
    """The position target of each of ``n`` vehicles, in each vehicle's own local NED frame.

    ``update`` is called once per tick with the velocities about to be sent; it returns the
    targets to send with them (NaN rows: send velocity only)."""

    def __init__(
        self,
        n: int,
        rest_lead_xy_m: float = REST_LEAD_XY_M,
        rest_lead_z_m: float = REST_LEAD_Z_M,
        lead_time_s: float = LEAD_TIME_S,
        max_lead_xy_m: float = MAX_LEAD_XY_M,
        max_lead_z_m: float = MAX_LEAD_Z_M,
        reset_jump_m: float = RESET_JUMP_M,
        tau_s: float = 0.25,
    ) -> None:
        self.tau_s = tau_s
        self.rest_lead_xy_m = rest_lead_xy_m
        self.rest_lead_z_m = rest_lead_z_m
        self.lead_time_s = lead_time_s
        self.max_lead_xy_m = max_lead_xy_m
        self.max_lead_z_m = max_lead_z_m
        self.reset_jump_m = reset_jump_m
        self.p_ref = np.full((n, 3), np.nan)
        #: the velocity the target moves with (the law's, through the tracking lag)
        self.v_ref = np.zeros((n, 3))
        #: each vehicle's clock rate against the ground station's (1 until measured)
        self.rate = np.ones(n)
        self.resets = np.zeros(n, dtype=np.int64)  # estimator resets followed, per vehicle
        self._last_local = np.full((n, 3), np.nan)
        self._last_t = np.full(n, np.nan)
        self._rate_t0 = np.full(n, np.nan)
        self._rate_boot0 = np.full(n, np.nan)
        self._rate_measured = np.zeros(n, dtype=bool)

    def update(
        self,
        now: float,
        dt: float,
        mask: NDArray[np.bool_],
        v_ned: NDArray[np.float64],
        p_local: NDArray[np.float64],
        v_local: NDArray[np.float64],
        vehicle_boot_s: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Targets (n, 3) for the vehicles in ``mask`` that the law sends ``v_ned`` (NED m/s,
        the feed-forward to send with them) for the next ``dt`` seconds; ``p_local`` /
        ``v_local`` are their latest local position and velocity (NaN where not known or
        stale), ``vehicle_boot_s`` the vehicle's own clock at that position. Rows outside
        ``mask`` or without a local position are NaN and are anchored again (on the vehicle,
        ``v_ref`` at its velocity) when they next come."""
        self._measure_rate(now, vehicle_boot_s)
        known = mask & np.isfinite(p_local).all(axis=1)
        # an estimator reset moves the local position by more than the velocity explains:
        # the target moves with it, keeping its lead
        step = p_local - self._last_local
        elapsed = np.nan_to_num(now - self._last_t, nan=0.0)[:, None]
        surprise = np.linalg.norm(step - v_local * elapsed, axis=1)
        jumped = known & np.isfinite(self.p_ref).all(axis=1) & (surprise > self.reset_jump_m)
        self.p_ref[jumped] += step[jumped]
        self.resets[jumped] += 1
        fresh = known & ~np.isfinite(self.p_ref).all(axis=1)
        self.p_ref[fresh] = p_local[fresh]
        self.v_ref[fresh] = np.nan_to_num(v_local[fresh])
        self.p_ref[~known] = np.nan
        self._last_local = np.where(known[:, None], p_local, np.nan)
        self._last_t = np.where(known, now, np.nan)
        # in the vehicle's own time: the velocity through the tracking lag, integrated; then
        # the lead kept bounded
        step_s = (dt * self.rate[known])[:, None]
        blend = 1.0 - np.exp(-step_s / self.tau_s) if self.tau_s > 0 else 1.0
        self.v_ref[known] += (v_ned[known] - self.v_ref[known]) * blend
        ahead = self.p_ref[known] + self.v_ref[known] * step_s
        self.p_ref[known] = p_local[known] + self._bounded(
            ahead - p_local[known], self.v_ref[known]
        )
        return self.p_ref.copy()

    def _bounded(
        self, lead: NDArray[np.float64], v_ref: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``lead`` (target - vehicle) within the bounds for a target moving at ``v_ref``."""
        out = lead.copy()
        speed_xy = np.hypot(v_ref[:, 0], v_ref[:, 1])
        bound_xy = np.minimum(self.max_lead_xy_m, self.rest_lead_xy_m + self.lead_time_s * speed_xy)
        bound_z = np.minimum(
            self.max_lead_z_m, self.rest_lead_z_m + self.lead_time_s * np.abs(v_ref[:, 2])
        )
        xy = np.hypot(lead[:, 0], lead[:, 1])
        scale = np.minimum(1.0, bound_xy / np.maximum(xy, 1e-12))
        out[:, :2] *= scale[:, None]
        out[:, 2] = np.clip(lead[:, 2], -bound_z, bound_z)
        return out

    def _measure_rate(self, now: float, boot_s: NDArray[np.float64]) -> None:
        """The vehicle's clock against ours, from its position timestamps (a SITL that runs
        slower than real time would otherwise be led too fast in its own time)."""
        ok = np.isfinite(boot_s)
        start = ok & ~np.isfinite(self._rate_t0)
        self._rate_t0[start], self._rate_boot0[start] = now, boot_s[start]
        span = now - self._rate_t0
        due = ok & np.isfinite(span) & (span >= RATE_WINDOW_S)
        if not due.any():
            return
        r = (boot_s[due] - self._rate_boot0[due]) / span[due]
        good = np.isfinite(r) & (r > 0)
        lo, hi = RATE_BOUNDS
        new = np.clip(r, lo, hi)
        rows = np.flatnonzero(due)
        first = ~self._rate_measured[rows]
        gain = np.where(first, 1.0, RATE_SMOOTHING)[good]  # the first measurement as it is
        self.rate[rows[good]] += gain * (new[good] - self.rate[rows[good]])
        self._rate_measured[rows[good]] = True
        # a clock that went back (a reboot) starts over
        self._rate_t0[rows], self._rate_boot0[rows] = now, boot_s[due]


def clamp_targets_to_fence(
    p_ref: NDArray[np.float64],
    fence_min_enu: NDArray[np.float64],
    fence_max_enu: NDArray[np.float64],
    home_enu: NDArray[np.float64],
    home_local: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Targets (n, 3, each vehicle's local NED) moved inside the geofence box (shared ENU),
    the box placed in each vehicle's frame through its home (shared ENU and local NED, as the
    fusion places the vehicle); rows whose home is not known yet, or NaN, stay as they are."""
    offset = home_local - enu_to_ned(home_enu)
    a = enu_to_ned(fence_min_enu) + offset
    b = enu_to_ned(fence_max_enu) + offset
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    ok = np.isfinite(offset).all(axis=1) & np.isfinite(p_ref).all(axis=1)
    out = p_ref.copy()
    out[ok] = np.clip(p_ref[ok], lo[ok], hi[ok])
    return out
