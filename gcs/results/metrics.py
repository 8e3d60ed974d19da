"""Per-vehicle and swarm metrics from a recorded run (offline simulation or telemetry log).

A ``RunRecord`` is the common currency: the offline simulator fills one, the ground station
fills one while flying, and a ``.tlog`` is turned into one from GLOBAL_POSITION_INT alone.
Metrics and reports are computed from records only, never from a controller's bookkeeping.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.results.summary_schema import RunSummary


@dataclass
class RunRecord:
    """Sampled trajectories of N vehicles over T samples, in the shared ENU frame (metres)."""

    scenario: str
    method: str  # "classic" | "priority" | any label (e.g. "tlog")
    sysid: NDArray[np.int64]  # (N,)
    mission: list[str]  # (N,)
    priority_rank: NDArray[np.int64]  # (N,) mission rank from the priority file (1 = most urgent)
    route: list[NDArray[np.float64]]  # N arrays (K_i, 3): planned waypoints, start first
    cruise_speed: NDArray[np.float64]  # (N,) m/s
    t: NDArray[np.float64]  # (T,) seconds since the start of the run
    p: NDArray[np.float64]  # (T, N, 3) positions; NaN where a vehicle was not observed
    v: NDArray[np.float64]  # (T, N, 3) velocities; NaN where unknown
    battery: NDArray[np.float64]  # (T, N) percent; NaN where unknown
    yielding: NDArray[np.bool_] | None = None  # (T, N) separation term active this tick
    arrival_radius_m: float = 0.1
    # (N, 3) where arrival is measured, as the law has it (gcs.control.route.arrival_points:
    # the hover point above a ground target); None: each route's last point
    arrival_points: NDArray[np.float64] | None = None
    collision_distance_m: float = 0.2
    safe_distance_m: float = 0.5
    extra: dict = field(default_factory=dict)  # free-form (late ticks, link stats, ...)

    @property
    def n(self) -> int:
        return int(self.sysid.shape[0])


# --------------------------------------------------------------------------------------------
# Metrics. Every function takes a record only; NaN samples (a vehicle not observed) are
# skipped, so records rebuilt from telemetry logs with gaps work the same way.
# --------------------------------------------------------------------------------------------

_DENSE_MAX_N = 300  # above this, pair distances per sample come from a KD-tree


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def arrival_index(record: RunRecord) -> NDArray[np.int64]:
    """First sample index at which each vehicle is within the arrival radius (-1: never)."""
    if record.t.size == 0:  # stopped before the flight began: nobody arrived
        return np.full(record.n, -1, dtype=np.int64)
    if record.arrival_points is not None:
        targets = np.asarray(record.arrival_points, float).reshape(record.n, 3)
    else:
        targets = np.array([np.asarray(r, float)[-1] for r in record.route])  # (N, 3)
    dist = np.linalg.norm(record.p - targets[None, :, :], axis=2)  # (T, N), NaN stays NaN
    inside = np.where(np.isfinite(dist), dist <= record.arrival_radius_m, False)
    first = np.argmax(inside, axis=0)
    return np.where(inside.any(axis=0), first, -1).astype(np.int64)


def path_length(p: NDArray[np.float64]) -> float:
    """Length of a sampled path (T, 3), joining the finite samples in order."""
    ok = np.isfinite(p).all(axis=1)
    q = p[ok]
    if q.shape[0] < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum())


def route_length(route: NDArray[np.float64]) -> float:
    """Length of a planned route (K, 3), start first."""
    r = np.asarray(route, float).reshape(-1, 3)
    return float(np.linalg.norm(np.diff(r, axis=0), axis=1).sum())


@dataclass(frozen=True)
class CloseApproach:
    """One episode of two vehicles closer than the safe distance, at its closest moment."""

    t: float
    sysid_a: int
    sysid_b: int
    distance_m: float
    point: tuple[float, float, float]  # midpoint of the two vehicles (ENU m)
    start_t: float
    end_t: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "t": self.t,
            "sysids": [self.sysid_a, self.sysid_b],
            "distance_m": self.distance_m,
            "point": list(self.point),
            "start_t": self.start_t,
            "end_t": self.end_t,
        }


def _pairs_below(
    record: RunRecord, radius: float
) -> tuple[float, NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Minimum pairwise separation over the run, and every (tick, i, j, d) with d < radius."""
    p = record.p
    t_count, n = p.shape[0], p.shape[1]
    best = np.inf
    ks: list[np.ndarray] = []
    iis: list[np.ndarray] = []
    jjs: list[np.ndarray] = []
    ds: list[np.ndarray] = []
    if n < 2 or t_count == 0:
        empty = np.zeros(0, dtype=np.int64)
        return np.nan, empty, empty, empty, np.zeros(0)
    if n <= _DENSE_MAX_N:
        iu, ju = np.triu_indices(n, k=1)
        chunk = max(1, int(2_000_000 // max(1, iu.size)))
        for t0 in range(0, t_count, chunk):
            block = p[t0 : t0 + chunk]
            d = np.linalg.norm(block[:, iu, :] - block[:, ju, :], axis=2)  # (C, P)
            finite = np.isfinite(d)
            if finite.any():
                best = min(best, float(d[finite].min()))
            with np.errstate(invalid="ignore"):
                tk, pk = np.nonzero(np.where(finite, d < radius, False))
            ks.append(tk + t0)
            iis.append(iu[pk])
            jjs.append(ju[pk])
            ds.append(d[tk, pk])
    else:
        for k in range(t_count):
            ok = np.flatnonzero(np.isfinite(p[k]).all(axis=1))
            if ok.size < 2:
                continue
            tree = cKDTree(p[k, ok])
            dd, _ = tree.query(p[k, ok], k=2)
            best = min(best, float(dd[:, 1].min()))
            pr = tree.query_pairs(radius, output_type="ndarray")
            if pr.size:
                a, b = ok[pr[:, 0]], ok[pr[:, 1]]
                ks.append(np.full(a.size, k))
                iis.append(a)
                jjs.append(b)
                ds.append(np.linalg.norm(p[k, a] - p[k, b], axis=1))
    cat = np.concatenate
    if not ks:
        empty = np.zeros(0, dtype=np.int64)
        return (best if np.isfinite(best) else np.nan), empty, empty, empty, np.zeros(0)
    return (
        best if np.isfinite(best) else np.nan,
        cat(ks).astype(np.int64),
        cat(iis).astype(np.int64),
        cat(jjs).astype(np.int64),
        cat(ds),
    )


def min_separation(record: RunRecord) -> float:
    """Smallest distance between any two observed vehicles over the run (NaN if none)."""
    return _pairs_below(record, 0.0)[0]


@dataclass(frozen=True)
class PairSpell:
    """Consecutive samples in which one pair stays within some distance, and its closest one."""

    first_k: int  # sample index where the spell starts
    last_k: int  # its last sample
    k: int  # the closest sample
    i: int  # the pair (vehicle rows, i < j)
    j: int
    distance: float  # at sample k


def pair_spells(
    ks: NDArray[np.int64], ii: NDArray[np.int64], jj: NDArray[np.int64], ds: NDArray[np.float64]
) -> list[PairSpell]:
    """Group pair samples (sample index, rows i < j, distance) into spells, pair by pair."""
    if ks.size == 0:
        return []
    order = np.lexsort((ks, jj, ii))
    ks, ii, jj, ds = ks[order], ii[order], jj[order], ds[order]
    new = np.ones(ks.size, dtype=bool)
    new[1:] = (ii[1:] != ii[:-1]) | (jj[1:] != jj[:-1]) | (ks[1:] != ks[:-1] + 1)
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], ks.size)
    spells = []
    for s, e in zip(starts, ends, strict=True):
        m = s + int(np.argmin(ds[s:e]))
        spells.append(
            PairSpell(int(ks[s]), int(ks[e - 1]), int(ks[m]), int(ii[m]), int(jj[m]), float(ds[m]))
        )
    return spells


def close_approaches(record: RunRecord, radius: float | None = None) -> list[CloseApproach]:
    """Episodes of vehicle pairs closer than ``radius`` (default: the safe distance).

    Consecutive samples below the radius form one episode; it is reported at its closest
    sample (time, sysid pair, distance, midpoint) - the paper's "potential collision points".
    Sorted by time.
    """
    r = record.safe_distance_m if radius is None else float(radius)
    _, ks, ii, jj, ds = _pairs_below(record, r)
    out: list[CloseApproach] = []
    for spell in pair_spells(ks, ii, jj, ds):
        k, i, j = spell.k, spell.i, spell.j
        mid = 0.5 * (record.p[k, i] + record.p[k, j])
        out.append(
            CloseApproach(
                t=float(record.t[k]),
                sysid_a=int(record.sysid[i]),
                sysid_b=int(record.sysid[j]),
                distance_m=spell.distance,
                point=(float(mid[0]), float(mid[1]), float(mid[2])),
                start_t=float(record.t[spell.first_k]),
                end_t=float(record.t[spell.last_k]),
            )
        )
    out.sort(key=lambda c: (c.t, c.sysid_a, c.sysid_b))
    return out


def _leg_remaining(route: NDArray[np.float64], point: NDArray[np.float64]) -> float:
    """Distance still ahead of ``point`` along the last leg of ``route`` (0 if past it)."""
    if route.shape[0] < 2:
        return 0.0
    leg = route[-1] - route[-2]
    length = float(np.linalg.norm(leg))
    if length == 0.0:
        return 0.0
    return max(0.0, float((route[-1] - point) @ leg) / length)


def vehicle_clock(record: RunRecord, i: int, k: int) -> dict[str, float | None] | None:
    """Vehicle ``i``'s own clock over a live run (None without one): its travel time up to
    sample ``k`` (None if it never arrived), how fast it ran against the run's clock, and the
    longest run time its clock stood still (``max_silence_s``: no new position reached the
    ground station, or the vehicle itself stalled).

    Why: a SITL that falls behind real time (a loaded machine) flies in its own, slower time;
    measured by the ground station's clock its flights look longer than they were. A silence
    says the law flew that vehicle on an old position for that long."""
    clock = record.extra.get("vehicle_clock_s")
    if clock is None or record.t.size == 0:
        return None
    c = np.asarray(clock, float)[:, i]
    ok = np.flatnonzero(np.isfinite(c))
    if ok.size < 2:
        return None
    first, last = int(ok[0]), int(ok[-1])
    travel = float(c[k] - c[first]) if k >= first and np.isfinite(c[k]) else None
    # the run times at which the clock moved on; the widest gap between two is a silence
    moved = ok[np.flatnonzero(np.diff(c[ok]) > 0) + 1]
    # the rate up to the clock's last move: a vehicle that stopped sending positions (PX4
    # without a global position estimate) would otherwise look slow by its final silence
    until = int(moved[-1]) if moved.size else last
    span = float(record.t[until] - record.t[first])
    rate = float(c[until] - c[first]) / span if span > 0 else None
    changes = np.concatenate(([first], moved, [last]))
    silence = float(np.max(np.diff(record.t[changes]))) if changes.size > 1 else 0.0
    return {"travel_time_s": travel, "rate": rate, "max_silence_s": silence}


def summarize(record: RunRecord) -> RunSummary:
    """The per-run object (``RunSummary`` of ``summary_schema``), from the record alone.

    Per vehicle: real distance = route length, travel distance = sampled path up to arrival
    plus the part of the last route leg still ahead of the arrival point (a drone counted as
    arrived inside the arrival radius still has those centimetres to fly; without them a
    straight flight would come out shorter than its route), or the whole path if it never
    arrived; real time = route length / cruise speed, travel time =
    time of the first sample within the arrival radius of the target (None if never), avoids =
    control ticks with the separation term active (None if the record has no such data).
    A live run's rows add ``vehicle_clock`` (see ``vehicle_clock``).
    Swarm: minimum pairwise separation and the number of vehicle pairs that ever came closer
    than the collision distance; duration = time span of the record.
    """
    arrive = arrival_index(record)
    t0 = float(record.t[0]) if record.t.size else 0.0
    vehicles = []
    for i in range(record.n):
        k = int(arrive[i])
        upto = record.p[: k + 1, i] if k >= 0 else record.p[:, i]
        travel_d = path_length(upto)
        if k >= 0:
            travel_d += _leg_remaining(np.asarray(record.route[i], float), record.p[k, i])
        real_d = route_length(record.route[i])
        bat = record.battery[:, i]
        bat_ok = bat[np.isfinite(bat)]
        clock = vehicle_clock(record, i, k)
        vehicles.append(
            {
                "sysid": int(record.sysid[i]),
                "mission": str(record.mission[i]),
                "priority_rank": int(record.priority_rank[i]),
                "battery_start": float(bat_ok[0]) if bat_ok.size else None,
                "battery_end": float(bat_ok[-1]) if bat_ok.size else None,
                "real_distance_m": real_d,
                "travel_distance_m": travel_d,
                "real_time_s": real_d / float(record.cruise_speed[i]),
                "travel_time_s": float(record.t[k]) - t0 if k >= 0 else None,
                "avoids": (
                    int(np.count_nonzero(record.yielding[:, i]))
                    if record.yielding is not None
                    else None
                ),
                "arrived": bool(k >= 0),
                **({} if clock is None else {"vehicle_clock": clock}),
            }
        )
    best, _, ii, jj, _ = _pairs_below(record, record.collision_distance_m)
    collided = {(int(a), int(b)) for a, b in zip(ii, jj, strict=True)}
    return {
        "vehicles": vehicles,
        "min_separation_m": _finite_or_none(best),
        "collisions": len(collided),
        "duration_s": float(record.t[-1]) - t0 if record.t.size else 0.0,
    }
