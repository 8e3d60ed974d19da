"""FlockController: the one stateful object both the offline simulator and the live swarm call.

Each tick it takes the swarm's state as arrays and returns velocity commands. It keeps the
route progress (current waypoint, arrival) and the avoidance velocity of every drone: the
paper's integrated flocking update ``V_{t+1} = V_t + dv`` acts on this avoidance part, which
decays with ``return_tau`` so a drone returns to its route once clear.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from gcs.control import flocking, priority, safety
from gcs.control.config import LawConfig
from gcs.control.fence import clamp_to_fence, fence_velocity_box
from gcs.control.neighbors import NeighborSearch, Pairs
from gcs.control.plan import VehiclePlan
from gcs.control.route import Nav, RouteTracker
from gcs.control.separation_filter import SeparationFilter, vertical_bounds

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

METHODS = ("classic", "priority")


class Status(IntEnum):
    """Vehicle status as the controller needs it. Anything but ACTIVE is an obstacle."""

    ACTIVE = 0
    LOST = 1
    LANDED = 2
    FAILSAFE = 3


@dataclass
class Command:
    """One tick's output for N vehicles (indices follow the ``specs`` order)."""

    v_cmd: Array  # (N, 3) ENU m/s; zero for vehicles that are not commanded
    commanded: BoolArray  # (N,) True where v_cmd should be sent (active, position known)
    yielding: BoolArray  # (N,) separation term active this tick (the paper's avoids counter)
    yield_pairs: NDArray[np.intp]  # (M, 2) rows (i, j): drone i yields to drone j
    arrived: BoolArray  # (N,) within the arrival radius of the target (latched)
    priority_order: NDArray[np.intp]  # (N,) indices by priority key, most important first
    hard: BoolArray  # (N,) hard safety bubble active this tick
    diag: dict[str, Any] = field(default_factory=dict)  # per-drone law internals (gains, fa, ...)

    def yield_to(self, i: int) -> list[int]:
        """Indices of the drones that drone ``i`` gives way to this tick."""
        return [int(j) for j in self.yield_pairs[self.yield_pairs[:, 0] == i, 1]]


class FlockController:
    """Classic or priority flocking for a fixed list of vehicles.

    ``method``: 'classic' (paper eq. 1, 2D, everyone avoids everyone) or 'priority'
    (paper eqs. 2-3, 3D, only lower-priority drones give way). ``ranks`` maps mission type to
    rank (1 = most urgent). ``step`` must be called at the control rate with live state;
    battery is live input, so the priority order may change in flight. ``groups`` (N,) labels
    independent swarms flown as one (a batch of offline runs, far apart): the global flock
    means and the filter's stopping rule are then taken per group.
    """

    def __init__(
        self,
        method: str,
        specs: Sequence[VehiclePlan],
        ranks: Mapping[str, int],
        cfg: LawConfig | None = None,
        neighbor_mode: str = "auto",
        fence: tuple[Array, Array] | None = None,
        fence_gain: float = 1.0,
        groups: NDArray[np.intp] | None = None,
    ) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r} (expected one of {METHODS})")
        if not specs:
            raise ValueError("FlockController needs at least one vehicle")
        self.method = method
        self.cfg = cfg or LawConfig()
        self.specs = list(specs)
        self.n = len(self.specs)
        self.sysid = np.array([s.sysid for s in self.specs], dtype=np.int64)
        self.route = RouteTracker(
            [s.waypoints for s in self.specs],
            np.array([s.cruise_speed_mps for s in self.specs], dtype=float),
        )
        self.rank = np.zeros(self.n, dtype=np.int64)
        self.set_ranks(ranks)
        self.search = NeighborSearch(
            self.cfg.cutoff, self.cfg.verlet_skin, self.cfg.kdtree_threshold, neighbor_mode
        )
        self.filter = SeparationFilter(self.cfg, method == "classic", neighbor_mode)
        self.u = np.zeros((self.n, 3))  # avoidance velocity (integrated flocking update)
        # geofence box (lo, hi) ENU metres: no command carries a vehicle through a wall
        self.fence = None if fence is None else (np.asarray(fence[0]), np.asarray(fence[1]))
        self.fence_gain = float(fence_gain)
        self.groups = None if groups is None else np.asarray(groups, np.intp).reshape(self.n)
        self._prev_cmd: Array | None = None
        self._order_cache: tuple[Array, NDArray[np.intp], NDArray[np.intp]] | None = None
        self._sentinel = np.stack(
            [
                1e7 + np.arange(self.n) * 10.0 * self.cfg.cutoff,
                np.full(self.n, 1e7),
                np.zeros(self.n),
            ],
            axis=1,
        )

    def set_ranks(self, ranks: Mapping[str, int]) -> None:
        """Replace the mission -> rank table (a reloaded priority file), effective next tick."""
        missing = sorted({s.mission for s in self.specs} - set(ranks))
        if missing:
            raise ValueError(f"no priority rank for mission(s): {', '.join(missing)}")
        self.rank = np.array([int(ranks[s.mission]) for s in self.specs], dtype=np.int64)

    @property
    def arrived(self) -> BoolArray:
        return self.route.arrived.copy()

    def _order(self, battery: Array) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Priority order, recomputed only when a rank or a battery bucket changed."""
        b = self.cfg.battery_bucket
        bucket = np.floor(battery / b) if b > 0 else battery.copy()
        key = np.concatenate([self.rank.astype(float), np.where(np.isfinite(bucket), bucket, -1)])
        if self._order_cache is None or not np.array_equal(key, self._order_cache[0]):
            order, pos = priority.priority_order(self.rank, battery, self.sysid, b)
            self._order_cache = (key, order, pos)
        return self._order_cache[1], self._order_cache[2]

    def _with_keep_right(self, sep: Array, movers: NDArray[np.intp], heading: Array) -> Array:
        """``sep`` plus the keep-right sidestep, computed for the drones that are avoiding."""
        if movers.size == 0:
            return sep
        rows = np.unique(movers)
        out = sep.copy()
        cfg = self.cfg
        out[rows] += flocking.keep_right(sep[rows], heading[rows], cfg.keep_right, cfg.head_on_deg)
        return out

    def _classic_terms(
        self,
        p: Array,
        v: Array,
        v_avg: Array,
        p_cm: Array,
        pairs: Pairs,
        flying: BoolArray,
        nav: Nav,
        terminal: Array,
        dt: float,
        parked: BoolArray,
    ) -> tuple[Array, NDArray[np.intp], NDArray[np.intp], Array, dict[str, Any]]:
        """Paper eq. 1 (2D): dv, directed avoidance pairs (mover, other), separation sum."""
        cfg, n = self.cfg, self.n
        # the unmodified law: every flying neighbour inside r_avoid is avoided (no near-miss
        # test); parked obstacles only on a near-miss course, else a drone whose target lies
        # between two landed drones is held off it for ever by their constant pushes
        both_fly = flying[pairs.i] & flying[pairs.j]
        m = (pairs.d < cfg.r_avoid) & (
            both_fly | priority.encounter_mask(pairs, v, cfg, parked=parked)
        )
        i, j, diff, d = pairs.i[m], pairs.j[m], pairs.diff[m], pairs.d[m]
        y = np.concatenate([i, j])
        lead = np.concatenate([j, i])
        dif = np.concatenate([diff, -diff])
        dd = np.concatenate([d, d])
        keep = flying[y]
        y, lead, dif, dd = y[keep], lead[keep], dif[keep], dd[keep]
        fade = flocking.edge_fade(dd, cfg.r_avoid, cfg.classic_fade)
        sep = flocking.separation_unit(y, dif, dd, n, fade)
        sep = self._with_keep_right(sep, y, nav.heading)
        dv = flocking.classic_dv(p, v, v_avg, p_cm, sep, cfg, dt, terminal)
        return dv, y, lead, sep, {}

    def _priority_terms(
        self,
        p: Array,
        v: Array,
        v_avg: Array,
        p_cm: Array,
        pairs: Pairs,
        flying: BoolArray,
        nav: Nav,
        terminal: Array,
        dt: float,
        parked: BoolArray,
        pos: NDArray[np.intp],
    ) -> tuple[Array, NDArray[np.intp], NDArray[np.intp], Array, dict[str, Any]]:
        """Paper eqs. 2-3 (3D): dv of the yielding drones only, yield pairs, separation sum."""
        cfg, n = self.cfg, self.n
        encounter = priority.encounter_mask(pairs, v, cfg, parked=parked)
        y, lead, dif, dd = priority.yield_pairs(pairs, pos, ~flying, flying, encounter)
        n_close, n_far = priority.neighbour_counts(pairs, n, cfg)
        k1p, k2p, k3p = priority.dynamic_gains(n_close, n_far, cfg)
        k1p, k2p = k1p * terminal, k2p * terminal
        fa = priority.adjustment_fa(dt, nav.d_target, n_close + n_far, cfg)
        sep = priority.separation_inverse_square(y, dif, dd, n)
        sep[:, 2] += priority.vertical_escape(y, dif, dd, p[:, 2], n, cfg)
        sep = self._with_keep_right(sep, y, nav.heading)
        dv = priority.priority_dv(p, v, v_avg, p_cm, sep, k1p, k2p, k3p, fa, dt)
        yielding = np.zeros(n, dtype=bool)
        yielding[y] = True
        dv[~yielding] = 0.0
        diag = {"n_close": n_close, "n_far": n_far, "k1p": k1p, "k2p": k2p, "k3p": k3p, "fa": fa}
        return dv, y, lead, sep, diag

    def _law_inputs(
        self, p_safe: Array, v: Array, flying: BoolArray, planar: bool
    ) -> tuple[Array, Array, Array, Array, Pairs]:
        """What the law's terms see: positions and velocities (flattened for the planar classic
        law), the flock's mean velocity and centre per drone, and the neighbour pairs."""
        cfg = self.cfg
        p_law = p_safe.copy()
        if planar:
            p_law[:, 2] = 0.0
        pairs = self.search.pairs(p_law)
        if self.groups is not None and cfg.flock_scope == "global":
            v_avg, p_cm = flocking.group_means(p_law, v, flying, self.groups)
        else:
            v_avg, p_cm = flocking.flock_means(p_law, v, flying, pairs, cfg)
        v_law = v.copy()
        if planar:
            v_law[:, 2] = 0.0
            v_avg[:, 2] = 0.0
        return p_law, v_law, v_avg, p_cm, pairs

    def _limited(
        self,
        cmd: Array,
        prev: Array,
        dt: float,
        commanded: BoolArray,
        flying: BoolArray,
        pairs: Pairs,
        nav: Nav,
        p_safe: Array,
        parked: BoolArray,
    ) -> tuple[Array, BoolArray, Array, tuple[Array, Array] | None]:
        """The safety limits in order: acceleration, hard bubble, speed, altitude, geofence.

        Returns the limited commands, the hard-bubble flags, each drone's altitude floor and
        the fence's velocity box (None without a fence), which the filter must respect too.
        """
        cfg = self.cfg
        cmd = np.where(commanded[:, None], safety.limit_accel(cmd, prev, dt, cfg.a_max), 0.0)
        rep, hard = safety.hard_bubble(pairs, self.n, nav.heading, flying, cfg)
        cmd += rep
        cmd = safety.limit_speed(cmd, cfg)
        floor = np.minimum(cfg.alt_min, nav.foot[:, 2] - cfg.route_dip)
        tz = self.route.target[:, 2]
        floor = np.where(tz < cfg.alt_min, np.maximum(floor, tz + cfg.target_clearance), floor)
        domes = safety.parked_domes(
            pairs, p_safe, flying, parked, cfg.parked_dome, self.route.target[:, :2]
        )
        floor = np.minimum(np.maximum(floor, domes), cfg.alt_max - cfg.climb_margin)
        limited = safety.limit_altitude(cmd, p_safe[:, 2], floor, cfg)
        cmd = np.where(flying[:, None], limited, cmd)
        box = None
        if self.fence is not None:
            cmd = clamp_to_fence(p_safe, cmd, self.fence[0], self.fence[1], self.fence_gain)
            box = fence_velocity_box(p_safe, self.fence[0], self.fence[1], self.fence_gain)
        cmd[~commanded] = 0.0
        return cmd, hard, floor, box

    def _hold_above_landed(
        self, cmd: Array, landing: BoolArray, landed: BoolArray, pairs: Pairs, p_safe: Array
    ) -> Array:
        """A drone landing on its target never comes down onto a landed one (two targets
        whose ground spots are closer than a drone's size): it holds above it instead."""
        if not landing.any():
            return cmd
        radius = priority.obstacle_radius(self.cfg)
        under = safety.parked_domes(pairs, p_safe, landing, landed, radius)
        held = safety.limit_altitude(cmd, p_safe[:, 2], under, self.cfg)
        out: Array = np.where(landing[:, None] & np.isfinite(under)[:, None], held, cmd)
        return out

    def _filtered(
        self,
        cmd: Array,
        p_safe: Array,
        p_seen: Array,
        v_seen: Array,
        prev: Array,
        dt: float,
        movable: BoolArray,
        flying: BoolArray,
        urgency: Array,
        floor: Array,
        box: tuple[Array, Array] | None,
        age: Array | None,
        diag: dict[str, Any],
    ) -> Array:
        """The separation filter over the limited commands; its figures go into ``diag``.

        ``p_safe`` has the sentinel where a position is unknown (for the altitude bounds),
        ``p_seen`` NaN there (the filter then ignores that drone).
        """
        vz_lo, vz_hi = vertical_bounds(p_safe[:, 2], floor, cmd[:, 2], flying, self.cfg)
        if box is not None:  # nor through a fence wall
            vz_lo = np.clip(vz_lo, box[0][:, 2], box[1][:, 2])
            vz_hi = np.clip(vz_hi, box[0][:, 2], box[1][:, 2])
        fr = self.filter(
            cmd,
            p_seen,
            v_seen,
            prev,
            dt,
            movable,
            urgency,
            vz_lo,
            vz_hi,
            age,
            None if box is None else (box[0][:, :2], box[1][:, :2]),
            self.groups,
        )
        diag.update(
            filter_active=fr.active,
            filter_infeasible=fr.infeasible,
            filter_correction=fr.correction,
            filter_pairs=fr.constraints,
            filter_residual=fr.residual,
        )
        return fr.v

    def step(
        self,
        t: float,
        dt: float,
        p: Array,
        v: Array,
        battery: Array,
        status: NDArray[np.int64] | None = None,
        age: Array | None = None,
    ) -> Command:
        """Commands for this tick from positions p, velocities v (N, 3), battery % (N,).

        ``status`` (N,) holds ``Status`` values (default: all ACTIVE); NaN positions mean
        "not observed" (no command, not a neighbour). ``t`` is the tick's time in seconds,
        kept for callers' logs; the law itself only integrates over ``dt``. ``age`` (N,) is
        the seconds since each drone's sample (default 0): the separation filter extrapolates
        over it and widens its distance.
        """
        cfg = self.cfg
        p, v, v_seen, battery, st, known, p_safe = self._observed(p, v, battery, status)
        active = known & (st == Status.ACTIVE)

        nav = self.route.update(p_safe, cfg, active)
        arrived = self.route.arrived.copy()
        flying = active & ~arrived

        planar = self.method == "classic"
        p_law, v_law, v_avg, p_cm, pairs = self._law_inputs(p_safe, v, flying, planar)
        order, pos = self._order(battery)
        terminal = flocking.terminal_fade(nav.d_target, cfg.terminal_radius)
        # on (or landing on) their own targets: avoided as obstacles of their real size only
        # (a lost or failsafe vehicle may still move: avoided as any neighbour)
        parked = known & ((st == Status.LANDED) | (arrived & active))
        args = (p_law, v_law, v_avg, p_cm, pairs, flying, nav, terminal, dt, parked)
        if planar:
            dv, y, lead, sep, diag = self._classic_terms(*args)
        else:
            dv, y, lead, sep, diag = self._priority_terms(*args, pos)
        self._integrate_avoidance(dv, flying, dt)

        cmd = nav.v_nav + self.u
        cmd[arrived] = (0.0, 0.0, -cfg.landing_speed)
        prev = v if self._prev_cmd is None else self._prev_cmd
        commanded = active.copy()
        cmd, hard, floor, box = self._limited(
            cmd, prev, dt, commanded, flying, pairs, nav, p_safe, parked
        )
        cmd = self._hold_above_landed(
            cmd, commanded & arrived, known & (st == Status.LANDED), pairs, p_safe
        )
        if cfg.filter:  # last stage: no pair may be driven within the protected distance
            urgency = np.where(arrived, -1.0, 0.0 if planar else pos.astype(float))
            p_seen = np.where(known[:, None], p, np.nan)
            # a drone landing on its own target is not moved aside (live, its autopilot's LAND
            # has it; displaced, it would land off its pad, an obstacle on someone else's)
            cmd = self._filtered(
                cmd,
                p_safe,
                p_seen,
                v_seen,
                prev,
                dt,
                commanded & ~arrived,
                flying,
                urgency,
                floor,
                box,
                age,
                diag,
            )
        self._prev_cmd = cmd.copy()

        diag.update(sep=sep, u=self.u.copy(), v_nav=nav.v_nav, flying=flying)
        return _command(cmd, commanded, y, lead, arrived, order, hard, diag)

    def _observed(
        self, p: Array, v: Array, battery: Array, status: NDArray[np.int64] | None
    ) -> tuple[Array, Array, Array, Array, NDArray[np.int64], BoolArray, Array]:
        """The tick's inputs as arrays of the swarm's shape: positions, velocities (0 where
        unknown), velocities as seen (NaN kept: the filter widens its distance there),
        batteries, statuses, which positions are known, and positions with the sentinel
        where not."""
        n = self.n
        p = np.asarray(p, float).reshape(n, 3)
        v = np.asarray(v, float).reshape(n, 3)
        battery = np.asarray(battery, float).reshape(n)
        st = np.zeros(n, np.int64) if status is None else np.asarray(status).reshape(n)
        known = cast(BoolArray, np.isfinite(p).all(axis=1))  # stubs: "or a scalar"; p is (n, 3)
        v_seen = v
        v = np.where(np.isfinite(v), v, 0.0)
        p_safe = np.where(known[:, None], p, self._sentinel)
        return p, v, v_seen, battery, st, known, p_safe

    def _integrate_avoidance(self, dv: Array, flying: BoolArray, dt: float) -> None:
        """The paper's ``V_{t+1} = V_t + dv`` on the avoidance part, decaying with
        ``return_tau``; zero for anyone not flying."""
        decay = np.exp(-dt / self.cfg.return_tau)
        self.u = self.u * decay + np.where(flying[:, None], dv, 0.0)
        self.u[~flying] = 0.0


def _command(
    cmd: Array,
    commanded: BoolArray,
    y: NDArray[np.intp],
    lead: NDArray[np.intp],
    arrived: BoolArray,
    order: NDArray[np.intp],
    hard: BoolArray,
    diag: dict[str, Any],
) -> Command:
    """The tick's ``Command``; drone ``y[k]`` yields to ``lead[k]``."""
    yielding = np.zeros(len(cmd), dtype=bool)
    yielding[y] = True
    ypairs = np.stack([y, lead], axis=1).astype(np.intp) if y.size else np.zeros((0, 2), np.intp)
    return Command(
        v_cmd=cmd,
        commanded=commanded,
        yielding=yielding,
        yield_pairs=ypairs,
        arrived=arrived,
        priority_order=order,
        hard=hard,
        diag=diag,
    )
