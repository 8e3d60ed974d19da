"""Separation filter: the last stage of both laws, the one that keeps pairs apart.

The flocking laws only push; pushes saturate at the acceleration limit and cancel between
opposite neighbours, so they promise nothing when everyone meets at once. This filter takes
the law's velocity commands and returns the closest commands (in a responsibility-weighted
sense) under which no pair can be driven within the protected distance.

Model. The autopilot tracks a velocity setpoint ``u`` through a first-order lag ``tau``
(``v' = (u - v) / tau``). The *lead point* ``q = p + tau v`` then moves exactly with the
command, ``q' = u``, and the command itself can only change by ``a_max dt`` per tick: ``(q, u)``
is a double integrator with bounded input, the setting of the acceleration-aware barrier of
Wang, Ames and Egerstedt (2017). The position is the lead point passed through the same lag, an
average of its recent past, so it stays outside the protected ball up to the bend of the lead
point's path, at most ``a_max tau^2 / 2``, added to the distance. Positions are first
extrapolated over the telemetry age, and the distance grows by what an unseen acceleration
could have moved the drone meanwhile.

Constraint. For a pair with lead-point gap ``g = |q_ij| - D`` and unit normal ``n``, the
closing speed after this tick, ``c = -n . (u_i - u_j)``, must not exceed the speed from which
the pair can still stop within the gap by braking at ``A = filter_accel_share a_max`` in
steps of one tick, ``c^2 / 2A + c dt / 2 <= g`` (inside the distance it must open at
``|g| / filter_horizon_s``). That bound holds again one tick later if the pair brakes by
``A dt``, so one pair is recursively feasible with half the acceleration to spare; by
convexity of the norm the linear constraint on the current normal is conservative. Each is a
half-space on ``(u_i, u_j)``. A pair whose positions are already inside the distance gets a
second one on the line of its positions (its lead points may have crossed).

Solver. Projected Jacobi ascent, with momentum, on one multiplier per pair: a pair's violation
is split between its two drones by responsibility, corrections add up per drone, each
drone's command is then put back inside its own set (acceleration ball around the previous
command, speed and altitude limits), repeat. Only pairs some reachable command could violate
take part (exact pruning by the acceleration ball), so the sweeps run over few pairs even
for 5000 drones.

Responsibility. Priority: the more urgent drone of a pair takes ``filter_urgent_share`` (0 by
default) and keeps its route; classic: half each. Obstacles (anything not movable) take none.
Where the responsible drone alone cannot make it, the pair falls back to half each.

Side rule. Every drone adds to its correction the same correction turned 90 degrees to the
right (times ``filter_side_gain``): two drones braking head-on both slide right, a ring of
drones braking at a common centre turns into a roundabout, so symmetric meetings do not
deadlock. The sidestep is normal to the pair's constraint, so it costs no safety.

Infeasible. If no command within the limits satisfies every constraint (drones already too
close after a link came back, a drone boxed in), the drones concerned are flagged, their
acceleration ball is dropped (the autopilot then brakes with all it has) and the sweeps go on
to the least-bad command: the one the iteration settles at, which spreads the violation.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.control.config import LawConfig
from gcs.control.neighbors import NeighborSearch

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]

_TOL = 1e-6  # m/s: a constraint violated by less than this counts as met
_MOMENTUM = 0.5  # heavy-ball factor of the dual ascent (about halves the sweeps needed)
_SENTINEL = 1e9  # where unknown drones are parked for the pair search


@dataclass
class FilterResult:
    """One tick of the filter for N drones."""

    v: Array  # (N, 3) filtered commands (equal to the input where nothing binds)
    active: BoolArray  # (N,) the command was changed
    infeasible: BoolArray  # (N,) no command within the limits met every constraint
    correction: Array  # (N,) |filtered - desired| m/s
    constraints: int  # pairs that took part in the solve
    residual: float  # worst remaining violation of a closing-speed bound (m/s), 0 if met


def stopping_speed(gap: Array, dt: float, accel: float, recover_s: float) -> Array:
    """Largest closing speed from which a pair can still stop within ``gap`` braking at
    ``accel`` in steps of ``dt``; inside (``gap < 0``) the negative opening speed required."""
    g: Array = np.asarray(gap, float)
    pos: Array = accel * (np.sqrt(0.25 * dt * dt + 2.0 * np.maximum(g, 0.0) / accel) - 0.5 * dt)
    return np.where(g >= 0.0, pos, g / recover_s)


def protected_distance(cfg: LawConfig) -> float:
    """Distance the filter keeps between lead points: the protected distance, the margin, and
    how far the lagging vehicle can bend inside its lead point's path."""
    tau = cfg.tracking_tau_s
    return cfg.filter_distance + cfg.filter_margin + 0.5 * cfg.a_max * tau * tau


def age_inflation(age: Array, cfg: LawConfig) -> Array:
    """How far a drone can be from its constant-velocity extrapolation after ``age`` seconds:
    half a_max age^2, and never more than a full speed reversal (2 v_max age)."""
    a: Array = np.asarray(age, float)
    return np.minimum(0.5 * cfg.a_max * a * a, 2.0 * math.hypot(cfg.v_max, cfg.vz_max) * a)


def vertical_bounds(
    z: Array, floor: Array, vz_des: Array, free: BoolArray, cfg: LawConfig
) -> tuple[Array, Array]:
    """The vertical speeds the law itself allows (speed limit, then the altitude band), so a
    filtered command stays within them; drones not ``free`` keep their vertical command."""
    zlo = cfg.alt_gain * (floor - z)
    zhi = np.maximum(cfg.alt_gain * (cfg.alt_max - z), zlo)
    lo = np.clip(-cfg.vz_max, zlo, zhi)
    hi = np.clip(cfg.vz_max, zlo, zhi)
    return np.where(free, lo, vz_des), np.where(free, hi, vz_des)


class SeparationFilter:
    """Per-tick safety projection of the law's commands (stateless apart from the pair cache).

    ``planar`` (the classic law) lets the filter change horizontal velocity only.
    """

    def __init__(self, cfg: LawConfig, planar: bool, neighbor_mode: str = "auto") -> None:
        self.cfg = cfg
        self.planar = planar
        self.axes = np.array([1.0, 1.0, 0.0]) if planar else np.ones(3)
        self.distance = protected_distance(cfg)
        self.neighbor_mode = neighbor_mode
        self._search = self._new_search(self.distance + 2.0 * cfg.v_max * cfg.filter_horizon_s)

    def _new_search(self, cutoff: float) -> NeighborSearch:
        cfg = self.cfg
        return NeighborSearch(cutoff, cfg.verlet_skin, cfg.kdtree_threshold, self.neighbor_mode)

    def _candidates(
        self, q: Array, speed: Array, infl: Array, accel: float, dt: float
    ) -> tuple[IntArray, IntArray, Array, Array]:
        """Every pair ``(i, j, q_i - q_j, |q_i - q_j|)`` that could have to start braking now,
        given the fastest each drone can fly this tick (``speed``): the cached search covers
        drones whose speed fits its radius, the few faster ones are searched farther."""
        base = self.distance + 2.0 * float(infl.max(initial=0.0))
        lag = dt + self.cfg.tracking_tau_s

        def radius(c: Array) -> Array:
            return base + c * c / (2.0 * accel) + c * lag

        pairs = self._search.pairs(q)
        pi, pj, diff, d = pairs.i, pairs.j, pairs.diff, pairs.d
        c_top = float(speed.max(initial=0.0))
        if radius(np.array(2.0 * c_top)) > self._search.cutoff:
            # c_ok: the speed two drones may both have for the cached radius to cover them
            room = max(self._search.cutoff - base, 0.0)
            c_ok = accel * (math.sqrt(lag * lag + 2.0 * room / accel) - lag) / 2.0
            fast = np.flatnonzero(speed > c_ok)
            extra = cKDTree(q).query_ball_point(q[fast], radius(speed[fast] + c_top))
            ei = np.repeat(fast, [len(e) for e in extra])
            ej = np.fromiter((j for e in extra for j in e), np.intp, ei.size)
            ed = q[ei] - q[ej]
            en = np.sqrt(np.einsum("ij,ij->i", ed, ed))
            # beyond the cached radius only (the rest is there), each pair once
            new = (en >= self._search.cutoff) & ((ei < ej) | (speed[ej] <= c_ok))
            ei, ej, ed, en = ei[new], ej[new], ed[new], en[new]
            flip = ei > ej
            ei, ej = np.where(flip, ej, ei), np.where(flip, ei, ej)
            ed[flip] *= -1.0
            pi, pj = np.concatenate([pi, ei]), np.concatenate([pj, ej])
            diff, d = np.concatenate([diff, ed]), np.concatenate([d, en])
        near = d <= radius(speed[pi] + speed[pj])
        return pi[near], pj[near], diff[near], d[near]

    def _rows(
        self,
        q: Array,
        ext: Array,
        speed: Array,
        infl: Array,
        accel: float,
        dt: float,
        movable: BoolArray,
        known: BoolArray,
    ) -> tuple[IntArray, IntArray, Array, Array]:
        """The constraint rows: pairs (i, j), unit normal from j to i, and gap to the distance.

        Each near pair of lead points ``q`` gets a row; pairs whose positions ``ext`` (not
        lead points) are already inside the distance get a second one on the line of their
        positions, to open along it (the lead points may have crossed: a fast pair seen late).
        """
        cfg = self.cfg
        pi, pj, diff, d = self._candidates(q, speed, infl, accel, dt)
        use = (movable[pi] | movable[pj]) & known[pi] & known[pj]
        pi, pj, diff, d = pi[use], pj[use], diff[use], d[use]
        nrm = diff / np.maximum(d, 1e-9)[:, None]
        tiny = d < 1e-9  # coincident lead points: any fixed normal will do
        nrm[tiny] = (1.0, 0.0, 0.0)
        gap = d - (self.distance + infl[pi] + infl[pj])
        pos_diff = ext[pi] - ext[pj]
        d_pos = np.sqrt(np.einsum("ij,ij->i", pos_diff, pos_diff))
        gap_pos = d_pos - (cfg.filter_distance + cfg.filter_margin + infl[pi] + infl[pj])
        close = np.flatnonzero(gap_pos < 0.0)
        if close.size:
            n_pos = pos_diff[close] / np.maximum(d_pos[close], 1e-9)[:, None]
            n_pos[d_pos[close] < 1e-9] = (1.0, 0.0, 0.0)
            pi, pj = np.concatenate([pi, pi[close]]), np.concatenate([pj, pj[close]])
            nrm = np.concatenate([nrm, n_pos])
            gap = np.concatenate([gap, gap_pos[close]])
        return pi, pj, nrm, gap

    def _solve(
        self,
        v_des: Array,
        movable: BoolArray,
        both: BoolArray,
        ri: Array,
        reach: Array,
        reachable: Callable[[Array], BoolArray],
        args: tuple[Any, ...],
        group: IntArray | None,
    ) -> tuple[Array, BoolArray, float, int]:
        """Commands meeting the rows: the responsible drone first, then shared, then least-bad.

        Returns the commands, the drones left infeasible, the residual violation and the
        number of rows solved.
        """
        cfg = self.cfg
        n = v_des.shape[0]
        pi, pj = args[0], args[1]
        out = v_des.copy()
        infeasible = np.zeros(n, dtype=bool)
        residual = 0.0
        n_solved = 0
        keep = np.flatnonzero(reachable(reach))
        if keep.size:
            solver = _Solver(keep, ri, reach, np.zeros(pi.size), *args, group=group)
            solver.run(cfg.filter_iterations)
            bad = solver.violated()
            if bad.any():  # the responsible drone alone cannot: share the pair
                fix = bad & both[keep]
                solver.ri[fix] = 0.5
                solver.run(cfg.filter_iterations)
                bad = solver.violated()
            if bad.any():  # no command within the limits: least-bad, full authority
                infeasible[pi[keep[bad]]] = True
                infeasible[pj[keep[bad]]] = True
                infeasible &= movable
                wide = np.where(infeasible, np.inf, reach)
                keep = np.flatnonzero(reachable(wide))
                share = ri.copy()
                share[solver.keep] = solver.ri
                solver = _Solver(keep, share, wide, solver.lam_full(), *args, group=group)
                solver.run(2 * cfg.filter_iterations)
            residual = solver.residual()
            n_solved = int(solver.keep.size)
            rows = solver.rows[movable[solver.rows]]
            out[rows] = solver.u_global(rows)
        return out, infeasible, residual, n_solved

    def __call__(
        self,
        v_des: Array,
        p: Array,
        v: Array,
        u_prev: Array,
        dt: float,
        movable: BoolArray,
        urgency: Array,
        vz_lo: Array,
        vz_hi: Array,
        age: Array | None = None,
        xy_box: tuple[Array, Array] | None = None,
        group: IntArray | None = None,
    ) -> FilterResult:
        """Filter ``v_des`` (N, 3) for drones at ``p`` (NaN: unknown) flying ``v``.

        ``u_prev`` is the previous command (centre of the acceleration ball), ``movable`` the
        drones whose command may change (the rest are obstacles flying ``v``), ``urgency``
        orders responsibility (lower = more urgent; equal = shared), ``vz_lo``/``vz_hi`` the
        vertical speeds allowed, ``age`` seconds since each drone's sample, ``xy_box`` the
        horizontal velocities allowed (N, 2) low / high (the geofence; default: any), ``group``
        (N,) labels independent swarms: each stops iterating once its own pairs are met, so a
        batch of far-apart runs gets the commands each run would get alone.
        """
        cfg = self.cfg
        n = v_des.shape[0]
        v_des = np.asarray(v_des, float)
        known, vel, infl, ext, q = self._lead_points(p, v, age)
        movable = np.asarray(movable, bool) & known

        # centre and radius of each drone's reachable set of commands this tick
        u0 = np.where(movable[:, None], np.asarray(u_prev, float), vel)
        reach = np.where(
            movable, np.maximum(cfg.a_max * dt, np.linalg.norm(v_des - u0, axis=1)), 0.0
        )
        u_hat = np.where(movable[:, None], v_des, vel)
        accel = cfg.filter_accel_share * cfg.a_max
        cap = math.hypot(cfg.v_max, cfg.vz_max) + cfg.a_max * dt
        speed = np.where(known, np.minimum(np.linalg.norm(u0, axis=1) + reach, cap), 0.0)
        pi, pj, nrm, gap = self._rows(q, ext, speed, infl, accel, dt, movable, known)
        cmax = stopping_speed(gap, dt, accel, cfg.filter_horizon_s)
        b = -cmax  # constraint: n . (u_i - u_j) >= b
        nm = nrm * self.axes
        nm_len: Array = np.sqrt(np.einsum("ij,ij->i", nm, nm))
        base: Array = np.einsum("ij,ij->i", nrm, u0[pi] - u0[pj])

        def reachable(r: Array) -> BoolArray:
            """Exact pruning: pairs that some command within reach ``r`` could violate."""
            return base - nm_len * (r[pi] + r[pj]) < b + _TOL

        ri = self._shares(urgency, movable, pi, pj)
        both = movable[pi] & movable[pj]

        if xy_box is None:
            xy_box = (np.full((n, 2), -np.inf), np.full((n, 2), np.inf))
        args = (pi, pj, nrm, nm, b, u_hat, u0, vz_lo, vz_hi, xy_box, self)
        out, infeasible, residual, n_solved = self._solve(
            v_des, movable, both, ri, reach, reachable, args, group
        )
        corr = np.linalg.norm(out - v_des, axis=1)
        return FilterResult(
            v=out,
            active=corr > _TOL,
            infeasible=infeasible,
            correction=corr,
            constraints=n_solved,
            residual=residual,
        )

    def _lead_points(
        self, p: Array, v: Array, age: Array | None
    ) -> tuple[BoolArray, Array, Array, Array, Array]:
        """Which positions are known, velocities (0 where unknown), each drone's distance
        inflation, its position extrapolated over its age, and its lead point (parked far
        away where its position is unknown)."""
        cfg = self.cfg
        n = len(p)
        known = cast(BoolArray, np.isfinite(p).all(axis=1))  # stubs: "or a scalar"; (n, 3) in
        v_ok = cast(BoolArray, np.isfinite(v).all(axis=1))  # as ``known``: v is (n, 3)
        vel: Array = np.where(v_ok[:, None], v, 0.0)
        ages = np.zeros(n) if age is None else np.asarray(age, float).reshape(n)
        ages = np.where(np.isfinite(ages), np.maximum(ages, 0.0), 1e3)
        # what we do not know grows the distance: an unseen acceleration, an unknown velocity
        infl: Array = age_inflation(ages, cfg) + np.where(v_ok, 0.0, cfg.v_max * cfg.tracking_tau_s)
        ext: Array = np.where(known[:, None], p, 0.0) + vel * ages[:, None]  # extrapolated
        lead = ext + vel * cfg.tracking_tau_s
        park = np.column_stack([_SENTINEL + np.arange(n) * 1e3, np.full(n, _SENTINEL), np.zeros(n)])
        q: Array = np.where(known[:, None], lead, park)
        return known, vel, infl, ext, q

    def _shares(self, urgency: Array, movable: BoolArray, pi: IntArray, pj: IntArray) -> Array:
        """Each row's share of responsibility for drone ``i``: the more urgent drone takes
        ``filter_urgent_share``, equals half each, an obstacle none."""
        s = self.cfg.filter_urgent_share
        urg_i, urg_j = urgency[pi], urgency[pj]
        ri = np.where(urg_i < urg_j, s, np.where(urg_i > urg_j, 1.0 - s, 0.5))
        return np.where(~movable[pj], 1.0, np.where(~movable[pi], 0.0, ri))


class _Solver:
    """Projected Jacobi ascent over the kept pairs, on the rows (drones) they touch."""

    def __init__(
        self,
        keep: IntArray,
        ri: Array,
        reach: Array,
        lam_full: Array,
        pi: IntArray,
        pj: IntArray,
        nrm: Array,
        nm: Array,
        b: Array,
        u_hat: Array,
        u0: Array,
        vz_lo: Array,
        vz_hi: Array,
        xy_box: tuple[Array, Array],
        owner: SeparationFilter,
        *,  # the callers spread the rows' arrays (``args`` of ``_solve``) positionally before it
        group: IntArray | None = None,
    ) -> None:
        self.keep = keep
        self._n_all = pi.shape[0]
        rows, inv = np.unique(np.concatenate([pi[keep], pj[keep]]), return_inverse=True)
        self.rows: IntArray = rows
        k = keep.shape[0]
        self.li, self.lj = inv[:k], inv[k:]
        self.nrm, self.nm, self.b = nrm[keep], nm[keep], b[keep]
        self.ri = ri[keep].copy()
        self.u_hat = u_hat[self.rows]
        self.u0 = u0[self.rows]
        self.reach = reach[self.rows]
        self.vz_lo = vz_lo[self.rows]
        self.vz_hi = vz_hi[self.rows]
        self.xy_lo = xy_box[0][self.rows]
        self.xy_hi = xy_box[1][self.rows]
        self.v_max = owner.cfg.v_max
        self.side = owner.cfg.filter_side_gain
        self.planar = owner.planar
        self.lam = lam_full[keep].copy()
        self.m2 = np.maximum(np.einsum("ij,ij->i", self.nm, self.nm), 1e-12)
        self.u = self.u_hat.copy()
        # per pair, the dense label of its group (None: all pairs stop together)
        self.gp: IntArray | None = None
        if group is not None:
            _, g = np.unique(np.asarray(group)[self.rows], return_inverse=True)
            self.gp = g.reshape(-1)[self.li]

    def lam_full(self) -> Array:
        """The multipliers on the whole candidate list (0 for pairs not kept)."""
        out = np.zeros(self._n_all)
        out[self.keep] = self.lam
        return out

    def _box(self, tgt: Array) -> Array:
        d = tgt - self.u0
        nd = np.linalg.norm(d, axis=1)
        scale = np.where(nd > self.reach, self.reach / np.maximum(nd, 1e-12), 1.0)
        u: Array = self.u0 + d * scale[:, None]
        h = np.hypot(u[:, 0], u[:, 1])
        u[:, :2] *= np.where(h > self.v_max, self.v_max / np.maximum(h, 1e-12), 1.0)[:, None]
        u[:, :2] = np.clip(u[:, :2], self.xy_lo, self.xy_hi)
        u[:, 2] = np.clip(u[:, 2], self.vz_lo, self.vz_hi)
        if self.planar:
            u[:, 2] = self.u_hat[:, 2]
        return u

    def _violation(self, u: Array) -> Array:
        rel = u[self.li] - u[self.lj]
        opening: Array = np.einsum("ij,ij->i", self.nrm, rel)  # n . (u_i - u_j)
        return self.b - opening

    def run(self, iters: int) -> None:
        """Jacobi ascent with heavy-ball momentum; stops at the first iterate meeting all."""
        r = self.rows.shape[0]
        li, lj, nm = self.li, self.lj, self.nm
        ri = self.ri
        rj = 1.0 - ri
        # Jacobi step of a pair: 1 / (pairs its busier drone is responsible in)
        cnt = np.bincount(li, ri > 0, r) + np.bincount(lj, rj > 0, r)
        step = 1.0 / (np.maximum(np.maximum(cnt[li], cnt[lj]), 1.0) * self.m2)
        y = self.lam.copy()
        for _ in range(iters):
            wi = y * ri
            wj = y * rj
            corr = np.empty((r, 3))
            for a in range(3):
                corr[:, a] = np.bincount(li, wi * nm[:, a], r) - np.bincount(lj, wj * nm[:, a], r)
            tgt = self.u_hat + corr
            tgt[:, 0] -= self.side * corr[:, 1]  # the same push turned right (z x corr)
            tgt[:, 1] += self.side * corr[:, 0]
            self.u = self._box(tgt)
            viol = self._violation(self.u)
            met = self._met(viol)
            if met.all():
                self.lam = y
                return
            lam = np.maximum(0.0, y + step * viol)
            y_next = lam + _MOMENTUM * (lam - self.lam)
            # a group whose pairs are all met stays at the iterate that met them
            self.lam = np.where(met, y, lam)
            y = np.where(met, y, y_next)

    def _met(self, viol: Array) -> BoolArray:
        """Pairs whose group has every pair met (all pairs, or none, without groups)."""
        if self.gp is None:
            return np.full(viol.shape, bool(viol.max(initial=0.0) < _TOL))
        open_ = np.bincount(self.gp, viol >= _TOL, int(self.gp.max(initial=0)) + 1)
        met: BoolArray = open_[self.gp] == 0
        return met

    def violated(self) -> BoolArray:
        return self._violation(self.u) > _TOL

    def residual(self) -> float:
        return float(max(0.0, self._violation(self.u).max(initial=0.0)))

    def u_global(self, rows: IntArray) -> Array:
        """Commands of the given global rows (all in ``self.rows``)."""
        return self.u[np.searchsorted(self.rows, rows)]
