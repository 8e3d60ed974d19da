"""Safety layer beyond the paper: hard separation bubble and speed/accel/altitude limits.

Applied after either law, to every commanded drone: inside ``r_hard`` everyone separates from
everyone (priority or not), and no command leaves the configured envelope.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs.control.config import LawConfig
from gcs.control.flocking import keep_right, row_norm, scatter_sum
from gcs.control.neighbors import Pairs

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def hard_bubble(
    pairs: Pairs, n: int, heading: Array, commanded: BoolArray, cfg: LawConfig
) -> tuple[Array, BoolArray]:
    """Repulsive velocity (N, 3) from every neighbour inside ``r_hard``, and who got one.

    Speed ``hard_gain (r_hard - d) / r_hard`` straight away from each such neighbour, plus the
    keep-right sidestep so a head-on pair inside the bubble still gets past.
    """
    m = pairs.d < cfg.r_hard
    i, j, diff, d = pairs.i[m], pairs.j[m], pairs.diff[m], pairs.d[m]
    unit = diff / np.maximum(d, 1e-9)[:, None]
    w = (cfg.hard_gain * (cfg.r_hard - d) / cfg.r_hard)[:, None]
    idx = np.concatenate([i, j])
    vec = np.concatenate([unit * w, -unit * w])
    rep = scatter_sum(idx, vec, n)
    if idx.size:
        rows = np.unique(idx)
        rep[rows] += keep_right(rep[rows], heading[rows], cfg.keep_right, cfg.head_on_deg)
    active = np.zeros(n, dtype=bool)
    active[idx] = True
    active &= commanded
    rep[~commanded] = 0.0
    return rep, active


def limit_accel(v_cmd: Array, v_prev: Array, dt: float, a_max: float) -> Array:
    """Limit the change of command per tick to ``a_max dt`` (vector norm)."""
    dv = v_cmd - v_prev
    norm = row_norm(dv)
    cap = a_max * dt
    scale = np.where(norm > cap, cap / np.maximum(norm, 1e-12), 1.0)
    return v_prev + dv * scale[:, None]


def limit_speed(v_cmd: Array, cfg: LawConfig) -> Array:
    """Horizontal speed <= v_max, |vertical speed| <= vz_max."""
    out = v_cmd.copy()
    h = np.hypot(out[:, 0], out[:, 1])
    scale = np.where(h > cfg.v_max, cfg.v_max / np.maximum(h, 1e-12), 1.0)
    out[:, :2] *= scale[:, None]
    out[:, 2] = np.clip(out[:, 2], -cfg.vz_max, cfg.vz_max)
    return out


def limit_altitude(v_cmd: Array, z: Array, floor: Array, cfg: LawConfig) -> Array:
    """Keep each drone inside [floor, alt_max]: vertical speed bounded by the gap to a limit."""
    out = v_cmd.copy()
    lo = cfg.alt_gain * (floor - z)
    hi = cfg.alt_gain * (cfg.alt_max - z)
    out[:, 2] = np.minimum(np.maximum(out[:, 2], lo), np.maximum(hi, lo))
    return out


def parked_domes(
    pairs: Pairs,
    p: Array,
    flying: BoolArray,
    parked: BoolArray,
    radius: float,
    target_xy: Array | None = None,
) -> Array:
    """Per drone, the lowest altitude (N,) that keeps it above the domes of ``radius`` over
    the parked drones it is horizontally within ``radius`` of (-inf: none near).

    A field of landed drones whose pads sit closer than the filter's reach leaves gaps a
    drone cannot fly through; above them it passes, and on its own target, at least the safe
    distance from every other, no dome reaches it. A parked drone closer than ``radius`` to a
    mover's own target (``target_xy``, (N, 2)) raises no dome for it: that target would be
    out of reach for ever."""
    out = np.full(p.shape[0], -np.inf)
    if radius <= 0:
        return out
    i, j = pairs.i, pairs.j
    m = (flying[i] & parked[j]) | (flying[j] & parked[i])
    if not m.any():
        return out
    i, j = i[m], j[m]
    mover = np.where(flying[i], i, j)
    still = np.where(flying[i], j, i)
    gap = p[mover, :2] - p[still, :2]
    near = np.einsum("ij,ij->i", gap, gap) < radius * radius
    if target_xy is not None:
        own = target_xy[mover] - p[still, :2]
        near &= np.einsum("ij,ij->i", own, own) >= radius * radius
    h2 = np.einsum("ij,ij->i", gap[near], gap[near])
    top = p[still[near], 2] + np.sqrt(radius * radius - h2)
    np.maximum.at(out, mover[near], top)
    return out
