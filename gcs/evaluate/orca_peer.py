"""ORCA (RVO2, through the ``pyrvo`` bindings) flying an evaluator scenario, as a peer to our laws.

Why: a table of arrival and separation means more beside the best-known reciprocal method
flown on the very same scenarios. ORCA's agents are holonomic discs in the plane, so the peer
flies each route's horizontal part: every agent prefers the velocity towards its next
waypoint at its cruise speed (slowing as the law brakes, ``v <= sqrt(2 a d)``), may go up to
the law's speed limit, and keeps twice its radius from every other: the radius is half the
distance our filter protects (collision distance + margin), the neighbour distance the law's
avoidance radius, the time horizon the filter's. A drone that reaches its last waypoint lands
there: it leaves ORCA's agents and becomes a static square obstacle of its size (ORCA has no
parked agents). Priorities do not exist in ORCA: everyone takes half.

The run comes back as a ``RunRecord`` whose every sample and route sit at one height (the
arrival height), so its distances, arrivals and collisions are measured in the plane it flew
in and ``gcs.evaluate.runs.run_row`` summarises it like any other run. ``pyrvo`` is optional
(``pip install ".[orca]"``); without it ``OrcaUnavailableError`` says how to get it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.control import LawConfig
from gcs.results.metrics import RunRecord
from gcs.scenario.law import arrival_points_of
from gcs.scenario.model import Scenario

Array = NDArray[np.float64]

CONTROL_HZ = 20.0
MAX_NEIGHBOURS = 16


class OrcaUnavailableError(RuntimeError):
    """The ``pyrvo`` bindings are not installed."""


def _pyrvo() -> Any:
    try:
        import pyrvo
    except ImportError:
        raise OrcaUnavailableError(
            "--peer orca needs the pyrvo bindings of RVO2: pip install pyrvo "
            '(or pip install ".[orca]")'
        ) from None
    return pyrvo


def check_available() -> None:
    """``OrcaUnavailableError`` (saying how to install it) unless ``pyrvo`` imports."""
    _pyrvo()


def _square(x: float, y: float, half: float) -> list[tuple[float, float]]:
    """A static obstacle's outline, counter-clockwise (as RVO2 wants it)."""
    return [(x - half, y - half), (x + half, y - half), (x + half, y + half), (x - half, y + half)]


def fly_orca(scenario: Scenario, cfg: LawConfig, timeout_s: float) -> RunRecord:
    """Fly ``scenario`` with ORCA under the law's radii and limits, until every drone has
    landed or ``timeout_s``; the sampled run as a planar ``RunRecord``."""
    rvo = _pyrvo()
    specs = scenario.vehicles
    n = len(specs)
    dt = 1.0 / CONTROL_HZ
    routes = [np.asarray(s.waypoints, float)[:, :2] for s in specs]  # start first
    cruise = np.array([s.cruise_speed_mps for s in specs], float)
    radius = 0.5 * (cfg.filter_distance + cfg.filter_margin)
    sim = rvo.RVOSimulator(
        dt, cfg.r_avoid, MAX_NEIGHBOURS, cfg.filter_horizon_s * 4, cfg.filter_horizon_s,
        radius, cfg.v_max,
    )  # fmt: skip
    for r in routes:
        sim.add_agent((float(r[0, 0]), float(r[0, 1])))
    leg = np.ones(n, dtype=np.intp)  # index of the waypoint each one flies to
    done = np.zeros(n, dtype=bool)
    p = np.array([r[0] for r in routes])
    v = np.zeros((n, 2))
    ts: list[float] = []
    ps: list[Array] = []
    vs: list[Array] = []
    steps = math.ceil(timeout_s / dt)
    timed_out = True
    for k in range(steps + 1):
        ts.append(k * dt)
        ps.append(p.copy())
        vs.append(v.copy())
        if done.all():
            timed_out = False
            break
        landed_now = _steer(sim, routes, leg, done, p, cruise, cfg)
        for i in landed_now:
            done[i] = True
            v[i] = 0.0
            far = 1e7 + 10.0 * i  # out of everyone's way: it is a square obstacle now
            sim.set_agent_position(int(i), (far, far))
            sim.set_agent_pref_velocity(int(i), (0.0, 0.0))
            sim.set_agent_velocity(int(i), (0.0, 0.0))
            sim.add_obstacle(_square(float(p[i, 0]), float(p[i, 1]), radius))
        if landed_now:
            sim.process_obstacles()
        sim.do_step()
        for i in np.flatnonzero(~done):
            pos, vel = sim.get_agent_position(int(i)), sim.get_agent_velocity(int(i))
            p[i] = (pos.x, pos.y)
            v[i] = (vel.x, vel.y)
    return _planar_record(scenario, cfg, routes, cruise, ts, ps, vs, timed_out)


def _steer(
    sim: Any,
    routes: list[Array],
    leg: NDArray[np.intp],
    done: NDArray[np.bool_],
    p: Array,
    cruise: Array,
    cfg: LawConfig,
) -> list[int]:
    """One tick's preferred velocities (towards each flying agent's next waypoint, braking
    on its last leg; ``leg`` advances in place); returns the agents that arrive now."""
    landed_now = []
    for i in np.flatnonzero(~done):
        route = routes[i]
        last = leg[i] == len(route) - 1
        to = route[leg[i]] - p[i]
        dist = float(np.hypot(*to))
        if last and dist < cfg.arrival_radius:
            landed_now.append(i)
            continue
        if not last and dist < cfg.waypoint_radius:
            leg[i] += 1
            to = route[leg[i]] - p[i]
            dist = float(np.hypot(*to))
            last = leg[i] == len(route) - 1
        speed = cruise[i]
        if last:
            speed = min(speed, math.sqrt(2.0 * cfg.brake_accel * dist))
        pref = to / dist * speed if dist > 1e-9 else np.zeros(2)
        sim.set_agent_pref_velocity(int(i), (float(pref[0]), float(pref[1])))
    return landed_now


def _planar_record(
    scenario: Scenario,
    cfg: LawConfig,
    routes: list[Array],
    cruise: Array,
    ts: list[float],
    ps: list[Array],
    vs: list[Array],
    timed_out: bool,
) -> RunRecord:
    """The sampled planar run as a ``RunRecord``, every sample and route at the arrival
    height."""
    specs = scenario.vehicles
    n = len(specs)
    height = float(arrival_points_of(scenario, cfg)[:, 2].max())
    t = np.array(ts)
    flat = np.full((t.size, n, 1), height)
    return RunRecord(
        scenario=scenario.name,
        method="orca",
        sysid=np.array([s.sysid for s in specs], dtype=np.int64),
        mission=[s.mission for s in specs],
        priority_rank=np.array([scenario.ranks[s.mission] for s in specs], dtype=np.int64),
        route=[np.column_stack([r, np.full(len(r), height)]) for r in routes],
        cruise_speed=cruise,
        t=t,
        p=np.concatenate([np.array(ps), flat], axis=2),
        v=np.concatenate([np.array(vs), np.zeros_like(flat)], axis=2),
        battery=np.tile([s.battery_pct for s in specs], (t.size, 1)).astype(float),
        arrival_radius_m=cfg.arrival_radius,
        arrival_points=np.column_stack([np.array([r[-1] for r in routes]), np.full(n, height)]),
        collision_distance_m=scenario.collision_distance_m,
        safe_distance_m=scenario.safe_distance_m,
        extra={"timed_out": timed_out, "source": "orca"},
    )
