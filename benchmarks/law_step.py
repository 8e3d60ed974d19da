"""Time one priority-law step (FlockController.step) for growing swarms.

Prints a table: mean milliseconds per step for N = 5 ... 5000 with the dense neighbour path,
the cKDTree Verlet-list path, a cKDTree path that searches afresh every tick (no reuse), and,
for N <= 200, a naive per-pair Python loop as the reference (checked to give the same
separation vectors and neighbour counts as the vectorised law).

The swarm: N drones at random in a square of side sqrt(N) metres and a 2 m altitude band
(about 3-4 neighbours within the law's 1.2 m cutoff each), every drone crossing the square at
0.3 m/s. Positions advance by the commanded velocity between steps, so the Verlet list is
rebuilt as often as real motion demands. Run:  python benchmarks/law_step.py [--quick]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import math
import time
from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from gcs.control import FlockController, LawConfig
from gcs.control.neighbors import NeighborSearch, dense_pairs
from gcs.scenario.model import VehicleSpec

RANKS = {"water": 1, "medicine": 2, "food": 3}
CPU_TIME = False  # --cpu: time with this process's CPU clock instead of the wall clock


def swarm(n: int, seed: int = 0) -> tuple[list[VehicleSpec], np.ndarray, np.ndarray]:
    """Specs, start positions and batteries of the benchmark swarm."""
    rng = np.random.default_rng(seed)
    side = math.sqrt(n) * 1.0
    start = np.column_stack([rng.uniform(0, side, (n, 2)), rng.uniform(0.5, 2.5, n)])
    target = np.column_stack([rng.uniform(0, side, (n, 2)), rng.uniform(0.5, 2.5, n)])
    target += np.where(np.linalg.norm(target - start, axis=1, keepdims=True) < 1.0, 2.0, 0.0)
    missions = rng.choice(list(RANKS), size=n, p=[0.1, 0.1, 0.8])
    battery = rng.uniform(10, 100, n)
    specs = [
        VehicleSpec(i + 1, str(missions[i]), float(battery[i]), start[i], target[i][None], 0.3)
        for i in range(n)
    ]
    return specs, start, battery


class PlainQueryPairs(NeighborSearch):
    """The straightforward version: a balanced tree and a Python set of pairs every tick."""

    def _rebuild(self, p: np.ndarray) -> None:
        found = cKDTree(p).query_pairs(self.cutoff)
        cand = np.array(list(found), dtype=np.intp).reshape(-1, 2)
        self._ci, self._cj = cand[:, 0].copy(), cand[:, 1].copy()
        self._ref = p.copy()
        self.rebuilds += 1


def time_steps(
    n: int, mode: str, steps: int, cfg: LawConfig, plain: bool = False
) -> tuple[float, int]:
    """Seconds per step (best batch mean) and the number of neighbour-list builds."""
    specs, p, battery = swarm(n)
    ctrl = FlockController("priority", specs, RANKS, cfg, neighbor_mode=mode)
    if plain:
        ctrl.search = PlainQueryPairs(cfg.cutoff, 0.0, 0, "kdtree")
    v = np.zeros((n, 3))
    dt = 0.05
    status = np.zeros(n, dtype=np.int64)
    for _ in range(3):  # warm-up
        cmd = ctrl.step(0.0, dt, p, v, battery, status)
        v = cmd.v_cmd
        p = p + v * dt
    builds0 = ctrl.search.rebuilds
    batch_means = []
    per_batch = max(1, steps // 4)
    clock = time.process_time if CPU_TIME else time.perf_counter
    for b in range(4):  # best of 4 batches: the machine is shared, contention only adds time
        total = 0.0
        for k in range(per_batch):
            t0 = clock()
            cmd = ctrl.step((b * per_batch + k) * dt, dt, p, v, battery, status)
            total += clock() - t0
            v = cmd.v_cmd
            p = p + v * dt
        batch_means.append(total / per_batch)
    return min(batch_means), ctrl.search.rebuilds - builds0


def naive_separation(
    p: np.ndarray, v: np.ndarray, pos: np.ndarray, flying: np.ndarray, cfg: LawConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pair Python loop: N_close, N_far and the inverse-square yield sum (no extras)."""
    n = p.shape[0]
    n_close = np.zeros(n)
    n_far = np.zeros(n)
    sep = np.zeros((n, 3))
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            dx = p[i, 0] - p[j, 0]
            dy = p[i, 1] - p[j, 1]
            dz = p[i, 2] - p[j, 2]
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            if d < cfg.r_close:
                n_close[i] += 1
            elif d < cfg.r_far:
                n_far[i] += 1
            if d >= cfg.r_avoid or not flying[i]:
                continue
            wx = v[i, 0] - v[j, 0]
            wy = v[i, 1] - v[j, 1]
            wz = v[i, 2] - v[j, 2]
            rdotw = dx * wx + dy * wy + dz * wz
            w2 = wx * wx + wy * wy + wz * wz
            miss2 = d * d - (rdotw * rdotw / max(w2, 1e-12) if rdotw < 0 else 0.0)
            near_miss = rdotw < 0 and miss2 < cfg.r_miss**2
            if not (near_miss or d < cfg.r_hold):
                continue
            if pos[j] < pos[i]:  # j goes first: i yields
                inv = 1.0 / max(d, 1e-6) ** 3
                sep[i, 0] += dx * inv
                sep[i, 1] += dy * inv
                sep[i, 2] += dz * inv
    return n_close, n_far, sep


def time_naive(n: int, cfg: LawConfig, repeats: int) -> float:
    """Seconds per naive pair loop, after checking it agrees with the vectorised law."""
    from gcs.control.priority import (
        encounter_mask,
        neighbour_counts,
        priority_order,
        separation_inverse_square,
        yield_pairs,
    )

    specs, p, battery = swarm(n)
    rng = np.random.default_rng(1)
    v = rng.normal(0, 0.3, (n, 3))
    rank = np.array([RANKS[s.mission] for s in specs])
    sysid = np.array([s.sysid for s in specs])
    _, pos = priority_order(rank, battery, sysid, cfg.battery_bucket)
    flying = np.ones(n, dtype=bool)
    pairs = dense_pairs(p, cfg.cutoff)
    nc, nf = neighbour_counts(pairs, n, cfg)
    y, _, dif, dd = yield_pairs(pairs, pos, ~flying, flying, encounter_mask(pairs, v, cfg))
    sep = separation_inverse_square(y, dif, dd, n)
    nc2, nf2, sep2 = naive_separation(p, v, pos, flying, cfg)
    assert np.array_equal(nc, nc2) and np.array_equal(nf, nf2), "neighbour counts differ"
    assert np.allclose(sep, sep2, rtol=1e-9, atol=1e-9), "separation differs"
    clock = time.process_time if CPU_TIME else time.perf_counter
    t0 = clock()
    for _ in range(repeats):
        naive_separation(p, v, pos, flying, cfg)
    return (clock() - t0) / repeats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps (for a smoke run)")
    ap.add_argument(
        "--cpu", action="store_true", help="process CPU time, not wall (on a busy machine)"
    )
    args = ap.parse_args()
    global CPU_TIME
    CPU_TIME = args.cpu
    steps = 20 if args.quick else 200
    cfg = LawConfig()
    fresh = replace(cfg, verlet_skin=1e-9)  # (almost) no skin: the list is rebuilt every tick
    clock = "process CPU" if args.cpu else "wall"
    print(f"priority-law step: {clock} ms per step (1 thread), best of 4 batch means;")
    print("  builds = neighbour-list builds / steps timed")
    print("  dense: all-pairs numpy; verlet: cKDTree pair list reused (skin 0.3 m);")
    print("  fresh: unbalanced cKDTree + ndarray pairs every tick; plain: balanced cKDTree +")
    print("  query_pairs set every tick; naive: per-pair Python loop (pair terms only)")
    head = f"{'N':>6} {'nbrs':>5} {'dense':>9} {'verlet':>8} {'builds':>8} {'fresh':>8}"
    print(head + f" {'plain':>8} {'naive':>9}")
    for n in (5, 50, 200, 1000, 5000):
        k = max(10, steps if n <= 1000 else steps // 2)
        _, p0, _ = swarm(n)
        nbrs = 2.0 * len(dense_pairs(p0, cfg.cutoff)) / n
        dense = time_steps(n, "dense", k if n <= 1000 else max(5, k // 10), cfg)[0]
        tree, builds = time_steps(n, "kdtree", k, cfg)
        fresh_t = time_steps(n, "kdtree", max(10, k // 2), fresh)[0]
        plain_t = time_steps(n, "kdtree", max(10, k // 2), cfg, plain=True)[0]
        naive = f"{time_naive(n, cfg, 3 if n <= 50 else 1) * 1e3:9.2f}" if n <= 200 else ""
        print(
            f"{n:>6} {nbrs:5.1f} {dense * 1e3:9.3f} {tree * 1e3:8.3f} {builds:>3}/{k:<4} "
            f"{fresh_t * 1e3:8.3f} {plain_t * 1e3:8.3f} {naive:>9}"
        )


if __name__ == "__main__":
    main()
