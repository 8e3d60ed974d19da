"""The classic (unmodified) flocking law, paper eq. 1, and the terms both laws share.

Classic: ``dv_i = k1 (v_avg - v_i) dt + k2 (p_cm - p_i) dt + k3 sum_j (p_i - p_j)/|p_i - p_j| dt``
in the horizontal plane only (altitude is left to the route). Every drone avoids every
neighbour inside ``r_avoid``. The separation sum is multiplied by ``dt`` here (the paper adds
it once per step) so the behaviour does not depend on the control rate.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs.control.config import LawConfig
from gcs.control.neighbors import Pairs

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]


def row_norm(a: Array) -> Array:
    """Euclidean norm of each row (cheaper than np.linalg.norm for small row counts)."""
    norms: Array = np.sqrt(np.einsum("ij,ij->i", a, a))
    return norms


def scatter_sum(index: IntArray, values: Array, n: int) -> Array:
    """Row sums of ``values`` (M, C) grouped by ``index`` (M,) into an (n, C) array."""
    out = np.zeros((n, values.shape[1]))
    if index.size:
        for c in range(values.shape[1]):
            out[:, c] = np.bincount(index, weights=values[:, c], minlength=n)
    return out


def alignment(v_avg: Array, v: Array, k1: Array | float, dt: float) -> Array:
    """Alignment term ``k1 (v_avg - v_i) dt``; ``k1`` may be per drone (N,)."""
    term: Array = np.asarray(k1, float).reshape(-1, 1) * (v_avg - v) * dt
    return term


def cohesion(p_cm: Array, p: Array, k2: Array | float, dt: float) -> Array:
    """Cohesion term ``k2 (p_cm - p_i) dt``; ``k2`` may be per drone (N,)."""
    term: Array = np.asarray(k2, float).reshape(-1, 1) * (p_cm - p) * dt
    return term


def flock_means(
    p: Array, v: Array, flying: BoolArray, pairs: Pairs, cfg: LawConfig
) -> tuple[Array, Array]:
    """Mean velocity and centre of mass each drone sees, (N, 3) each.

    'global' scope (the paper): means over every flying drone. 'local': over the flying
    drones within ``r_far`` of each drone, itself included.
    """
    n = p.shape[0]
    if not flying.any():
        return v.copy(), p.copy()
    if cfg.flock_scope == "global":
        v_avg = v[flying].mean(axis=0)
        p_cm = p[flying].mean(axis=0)
        return np.broadcast_to(v_avg, (n, 3)).copy(), np.broadcast_to(p_cm, (n, 3)).copy()
    near = pairs.d < cfg.r_far
    i, j = pairs.i[near], pairs.j[near]
    both = np.concatenate([i, j])
    other = np.concatenate([j, i])
    use = flying[other]
    both, other = both[use], other[use]
    count = np.bincount(both, minlength=n).astype(float) + flying
    v_sum = scatter_sum(both, v[other], n) + v * flying[:, None]
    p_sum = scatter_sum(both, p[other], n) + p * flying[:, None]
    safe = np.maximum(count, 1.0)[:, None]
    v_avg = np.where(count[:, None] > 0, v_sum / safe, v)
    p_cm = np.where(count[:, None] > 0, p_sum / safe, p)
    return v_avg, p_cm


def group_means(p: Array, v: Array, flying: BoolArray, group: IntArray) -> tuple[Array, Array]:
    """The global flock means taken per group (N, 3) each: independent swarms flown by one
    controller (a batch of offline runs) must not pull on each other. A drone whose group has
    no flying drone sees its own velocity and position, as ``flock_means`` does."""
    n = p.shape[0]
    w = flying.astype(float)
    count = np.bincount(group, weights=w, minlength=int(group.max(initial=0)) + 1)
    safe = np.maximum(count, 1.0)[:, None]
    v_sum = scatter_sum(group, v * w[:, None], count.size) / safe
    p_sum = scatter_sum(group, p * w[:, None], count.size) / safe
    some = (count > 0)[group][:, None]
    return np.where(some, v_sum[group], v).reshape(n, 3), np.where(some, p_sum[group], p)


def separation_unit(
    yielder: IntArray, diff: Array, d: Array, n: int, weight: Array | None = None
) -> Array:
    """Classic separation sum ``sum_j w_j (p_i - p_j) / |p_i - p_j|`` for directed pairs.

    ``yielder[m]`` is the drone that moves away, ``diff[m] = p_yielder - p_other``;
    ``weight`` (default 1: the paper's form) lets the caller fade a pair in.
    """
    unit = diff / np.maximum(d, 1e-9)[:, None]
    if weight is not None:
        unit = unit * weight[:, None]
    return scatter_sum(yielder, unit, n)


def terminal_fade(d_target: Array, radius: float) -> Array:
    """Weight of alignment and cohesion: 1 far from the target, 0 on it (linear inside radius).

    The flock's pull (toward a centre of mass metres away) would otherwise hold a drone a
    few centimetres off its target for ever; separation is never faded.
    """
    if radius <= 0:
        return np.ones_like(d_target)
    weight: Array = np.clip(np.asarray(d_target, float) / radius, 0.0, 1.0)
    return weight


def edge_fade(d: Array, radius: float, band: float) -> Array:
    """1 inside ``radius - band``, falling linearly to 0 at ``radius``.

    The unit-vector push has the same strength at any distance, so without a fade a
    neighbour crossing the avoidance radius switches a full push on in one tick, and tiny
    timing differences (telemetry latency) change the outcome of an encounter.
    """
    if band <= 0:
        return np.where(d < radius, 1.0, 0.0)
    return np.clip((radius - d) / band, 0.0, 1.0)


def keep_right(sep: Array, heading: Array, ratio: float, head_on_deg: float = 60.0) -> Array:
    """Turn a push that points (nearly) straight back into a sidestep: the head-on rule.

    Two drones meeting head-on on one line push each other straight back along their routes
    and would stall. The sidestep goes to the side the push already leans to (away from the
    neighbour); a push with no sideways part at all (exactly head-on) steps right, the
    rules-of-the-air convention, so both drones of a head-on pair pass left side to left
    side. Its size is ``ratio`` times the opposing part of the push, faded in linearly as the
    push comes within ``head_on_deg`` of straight back. Returns the extra horizontal vector
    (N, 3) to add to ``sep``.
    """
    h = heading[:, :2]
    hn = row_norm(h)
    ok = hn > 1e-6
    hu = np.where(ok[:, None], h / np.maximum(hn, 1e-12)[:, None], 0.0)
    oppose = np.maximum(0.0, -np.einsum("ij,ij->i", sep[:, :2], hu))
    mag = row_norm(sep[:, :2])
    cos_back = oppose / np.maximum(mag, 1e-12)
    cos_thr = np.cos(np.radians(head_on_deg))
    fade = np.clip((cos_back - cos_thr) / max(1.0 - cos_thr, 1e-9), 0.0, 1.0)
    right = np.stack([hu[:, 1], -hu[:, 0], np.zeros_like(hn)], axis=1)
    lateral = np.einsum("ij,ij->i", sep[:, :2], right[:, :2])
    # within ~3 degrees of straight back counts as exactly head-on: keep right
    side = np.where(lateral < -0.05 * oppose, -1.0, 1.0)
    push: Array = ratio * (side * fade * oppose)[:, None] * right
    return push


def classic_dv(
    p: Array,
    v: Array,
    v_avg: Array,
    p_cm: Array,
    sep: Array,
    cfg: LawConfig,
    dt: float,
    flock_scale: Array | float = 1.0,
) -> Array:
    """Classic velocity change (paper eq. 1), horizontal only: z components are zero.

    ``flock_scale`` (N,) multiplies alignment and cohesion (see ``terminal_fade``).
    """
    scale = np.asarray(flock_scale, float)
    dv = alignment(v_avg, v, cfg.k1 * scale, dt) + cohesion(p_cm, p, cfg.k2 * scale, dt)
    dv += cfg.k3_classic * sep * dt
    dv[:, 2] = 0.0
    return dv
