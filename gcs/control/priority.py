"""The priority order and the modified flocking law (paper eqs. 2-3, 3D).

    dv_i = fa_i (k1' (v_avg - v_i) dt + k2' (p_cm - p_i) dt
                 + k3' sum_{j in Y(i)} (p_i - p_j) / |p_i - p_j|^3 dt)

applied only to drones that must yield to someone (Y(i) non-empty inside ``r_avoid``): the
most important drone of an encounter keeps its route, the others give way.
"""

from __future__ import annotations

from typing import cast

import numpy as np
from numpy.typing import NDArray

from gcs.control.config import LawConfig
from gcs.control.flocking import alignment, cohesion, row_norm, scatter_sum
from gcs.control.neighbors import Pairs

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]


def priority_order(
    rank: NDArray[np.int64],
    battery_pct: Array,
    sysid: NDArray[np.int64],
    bucket_pct: float = 1.0,
) -> tuple[IntArray, IntArray]:
    """Total order by key (mission rank, battery bucket, sysid); lower key = more important.

    Urgent missions first; within a rank the lower battery goes first (it can least afford a
    detour); the sysid breaks exact ties. Unknown (NaN) battery sorts last within its rank.
    Returns ``order`` (indices, most important first) and ``pos`` (index -> place in order).
    """
    bat = np.where(np.isfinite(battery_pct), battery_pct, np.inf)
    bucket = np.floor(bat / bucket_pct) if bucket_pct > 0 else bat
    order = np.lexsort((np.asarray(sysid), bucket, np.asarray(rank))).astype(np.intp)
    pos = np.empty_like(order)
    pos[order] = np.arange(order.size)
    return order, pos


def encounter_mask(
    pairs: Pairs, v: Array, cfg: LawConfig, parked: BoolArray | None = None
) -> BoolArray:
    """Pairs that need avoiding: inside ``r_hold``, or inside ``r_avoid`` on a near miss.

    A near miss: the gap is closing and, flying on straight, the two would pass closer than
    ``r_miss`` (closest point of approach of the relative motion). With
    ``yield_only_closing`` off every pair inside ``r_avoid`` counts (the paper's rule).

    A pair with a ``parked`` drone (landed, or arrived and landing on its own target: it does
    not move out of the way,
    and it does not come closer) is avoided only within the protected distance
    (``obstacle_radius``): held off any farther, a drone whose target lies closer to a parked
    one than ``r_miss`` would hover beside its target for ever (16 drones onto pads 0.6 m
    apart left 2 hovering 0.13-0.16 m off theirs, pushed by the landed drones around them).
    """
    inside = pairs.d < cfg.r_avoid
    if not cfg.yield_only_closing and parked is None:
        return inside
    idx = np.flatnonzero(inside)
    d = pairs.d[idx]
    r_hold = np.full(idx.size, cfg.r_hold)
    r_miss = np.full(idx.size, cfg.r_miss)
    if parked is not None:
        static = parked[pairs.i[idx]] | parked[pairs.j[idx]]
        r_obstacle = obstacle_radius(cfg)
        r_hold = np.where(static, np.minimum(r_hold, r_obstacle), r_hold)
        r_miss = np.where(static, np.minimum(r_miss, r_obstacle), r_miss)
        if not cfg.yield_only_closing:
            out = np.zeros(inside.shape, dtype=bool)
            out[idx] = ~static | (d < r_obstacle)
            return out
    rel = v[pairs.i[idx]] - v[pairs.j[idx]]
    diff = pairs.diff[idx]
    rdotw = np.einsum("ij,ij->i", diff, rel)
    w2 = np.einsum("ij,ij->i", rel, rel)
    closing = rdotw < 0.0
    # squared miss distance |r|^2 - (r.w)^2/|w|^2 of the straight-line relative motion
    miss2 = d**2 - np.where(closing, rdotw**2 / np.maximum(w2, 1e-12), 0.0)
    near_miss = closing & (miss2 < r_miss**2)
    out = np.zeros(inside.shape, dtype=bool)
    out[idx] = near_miss | (d < r_hold)
    return out


def obstacle_radius(cfg: LawConfig) -> float:
    """How far a parked drone is avoided: the distance the filter protects (its size and
    margin), below the safe distance between targets, so every target stays reachable."""
    return cfg.filter_distance + cfg.filter_margin


def yield_pairs(
    pairs: Pairs, pos: IntArray, obstacle: BoolArray, flying: BoolArray, mask: BoolArray
) -> tuple[IntArray, IntArray, Array, Array]:
    """Directed pairs (yielder, leader) among the pairs in ``mask``: who gives way to whom.

    Obstacles (lost, landed, arrived, failsafe) rank above every flying drone; a flying drone
    yields to any neighbour ahead of it in the order. Returns yielder, leader,
    ``diff = p_yielder - p_leader`` and the distance.
    """
    m = mask
    i, j, diff, d = pairs.i[m], pairs.j[m], pairs.diff[m], pairs.d[m]
    key_i = np.where(obstacle[i], -1, pos[i])
    key_j = np.where(obstacle[j], -1, pos[j])
    i_yields = key_i > key_j
    y = np.where(i_yields, i, j)
    lead = np.where(i_yields, j, i)
    diff = np.where(i_yields[:, None], diff, -diff)
    keep = flying[y] & (key_i != key_j)
    return y[keep], lead[keep], diff[keep], d[keep]


def neighbour_counts(pairs: Pairs, n: int, cfg: LawConfig) -> tuple[Array, Array]:
    """N_close (d < r_close) and N_far (r_close <= d < r_far) per drone."""
    close = pairs.d < cfg.r_close
    far = (~close) & (pairs.d < cfg.r_far)
    n_close = np.bincount(pairs.i[close], minlength=n) + np.bincount(pairs.j[close], minlength=n)
    n_far = np.bincount(pairs.i[far], minlength=n) + np.bincount(pairs.j[far], minlength=n)
    return n_close.astype(float), n_far.astype(float)


def dynamic_gains(n_close: Array, n_far: Array, cfg: LawConfig) -> tuple[Array, Array, Array]:
    """k1' = k1/(1+a1 N_close), k2' = k2/(1+a2 N_close), k3' = k3 max(0, 1 - a3 N_far)."""
    k1p = cfg.k1 / (1.0 + cfg.a1 * n_close)
    k2p = cfg.k2 / (1.0 + cfg.a2 * n_close)
    k3p = cfg.k3 * np.maximum(0.0, 1.0 - cfg.a3 * n_far)
    return k1p, k2p, k3p


def adjustment_fa(dt: float, d_target: Array, rho: Array, cfg: LawConfig) -> Array:
    """fa = exp(-lambda dt) (1 + A / (1 + exp(-B (d_target - D)))) (1 + G log(1 + rho))."""
    damping = np.exp(-cfg.fa_lambda * dt)
    z = np.clip(-cfg.fa_steep * (np.asarray(d_target, float) - cfg.fa_mid), -60.0, 60.0)
    path = 1.0 + cfg.fa_amp / (1.0 + np.exp(z))
    density = 1.0 + cfg.fa_density * np.log1p(np.asarray(rho, float))
    fa: Array = damping * path * density
    return fa


def separation_inverse_square(yielder: IntArray, diff: Array, d: Array, n: int) -> Array:
    """Modified separation sum ``sum_{j in Y(i)} (p_i - p_j) / |p_i - p_j|^3``."""
    return scatter_sum(yielder, diff / np.maximum(d, 1e-6)[:, None] ** 3, n)


def vertical_escape(
    yielder: IntArray,
    diff: Array,
    d: Array,
    z: Array,
    n: int,
    cfg: LawConfig,
) -> Array:
    """Vertical push (N,) for yielders: a level encounter gives no z in the 3D separation.

    Per pair the yielder moves away from the leader's altitude; if the two are level (within
    ``level_eps``) it climbs, or descends when within ``climb_margin`` of ``alt_max``. The
    strength is ``vertical_ratio`` times the pair's horizontal inverse-square push.
    """
    dz = diff[:, 2]
    sign = np.where(dz > cfg.level_eps, 1.0, np.where(dz < -cfg.level_eps, -1.0, 1.0))
    level = np.abs(dz) <= cfg.level_eps
    near_ceiling = z[yielder] > cfg.alt_max - cfg.climb_margin
    sign = np.where(level & near_ceiling, -1.0, sign)
    h = row_norm(diff[:, :2])
    push = cfg.vertical_ratio * sign * h / np.maximum(d, 1e-6) ** 3
    if not yielder.size:
        return np.zeros(n)
    # float64 with float weights; numpy's stubs say intp whatever the weights
    return cast(Array, np.bincount(yielder, weights=push, minlength=n))


def priority_dv(
    p: Array,
    v: Array,
    v_avg: Array,
    p_cm: Array,
    sep: Array,
    k1p: Array,
    k2p: Array,
    k3p: Array,
    fa: Array,
    dt: float,
) -> Array:
    """Modified velocity change (paper eq. 3) in 3D, before masking to the yielding drones."""
    inner = alignment(v_avg, v, k1p, dt) + cohesion(p_cm, p, k2p, dt)
    inner += k3p[:, None] * sep * dt
    return fa[:, None] * inner
