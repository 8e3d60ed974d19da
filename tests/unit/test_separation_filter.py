"""The separation filter on its own: pairs, obstacles, crowds, the empty set, limits, age."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gcs.control import FlockController, LawConfig
from gcs.control.fence import clamp_to_fence, fence_velocity_box
from gcs.control.separation_filter import (
    SeparationFilter,
    age_inflation,
    protected_distance,
    stopping_speed,
)
from gcs.scenario.model import VehicleSpec
from swarm_base.dynamics import Fleet

CFG = LawConfig()
DT = 0.05


def fly(
    start: np.ndarray,
    target: np.ndarray,
    speed: np.ndarray,
    *,
    movable: np.ndarray | None = None,
    urgency: np.ndarray | None = None,
    planar: bool = False,
    cfg: LawConfig = CFG,
    seconds: float = 40.0,
    fence: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict:
    """Drones each commanded straight at its target (no law, no avoidance of their own),
    filtered, flown on the emulator's lagging point-mass model. Returns the track and stats."""
    n = start.shape[0]
    movable = np.ones(n, bool) if movable is None else movable
    urgency = np.zeros(n) if urgency is None else urgency
    filt = SeparationFilter(cfg, planar)
    fleet = Fleet(start)
    fleet.motors_on[:] = True
    fleet.ground_z[:] = -100.0
    prev = np.zeros((n, 3))
    track, infeasible, changed = [], np.zeros(n, bool), np.zeros(n, bool)
    for _ in range(int(seconds / DT)):
        to = target - fleet.p
        dist = np.linalg.norm(to, axis=1, keepdims=True)
        v_des = np.where(dist > 0.02, to / np.maximum(dist, 1e-9) * speed[:, None], 0.0)
        v_des = np.where(dist > 0.02, v_des, 0.0)
        v_des[~movable] = 0.0
        # the law's own acceleration limit comes before the filter
        dv = v_des - prev
        nv = np.linalg.norm(dv, axis=1, keepdims=True)
        v_des = prev + dv * np.minimum(1.0, cfg.a_max * DT / np.maximum(nv, 1e-12))
        v_des[~movable] = 0.0
        big = np.full(n, 10.0)
        box = None
        if fence is not None:
            v_des = clamp_to_fence(fleet.p, v_des, *fence, 1.0)
            lo, hi = fence_velocity_box(fleet.p, *fence, 1.0)
            box = (lo[:, :2], hi[:, :2])
        res = filt(v_des, fleet.p, fleet.v, prev, DT, movable, urgency, -big, big, None, box)
        infeasible |= res.infeasible
        changed |= res.active
        prev = res.v.copy()
        fleet.set_velocity(np.where(movable[:, None], res.v, 0.0))
        for _ in range(10):
            fleet.step(DT / 10)
        track.append(fleet.p.copy())
    tr = np.array(track)
    diff = tr[:, :, None, :] - tr[:, None, :, :]
    d = np.linalg.norm(diff, axis=3)
    d[:, np.arange(n), np.arange(n)] = np.inf
    return {
        "track": tr,
        "min_sep": float(d.min()),
        "final_err": np.linalg.norm(tr[-1] - target, axis=1),
        "infeasible": infeasible,
        "changed": changed,
    }


def test_stopping_speed_is_recursively_feasible() -> None:
    """Braking by accel dt from the bound leaves the pair within the bound one tick later."""
    a = 1.0
    g = np.linspace(0.0, 2.0, 201)
    c = stopping_speed(g, DT, a, 0.5)
    assert np.all(np.diff(c) > 0) and c[0] == 0.0
    g_next = g - c * DT
    assert np.all(stopping_speed(g_next, DT, a, 0.5) >= c - a * DT - 1e-12)
    assert stopping_speed(np.array([-0.1]), DT, a, 0.5)[0] == pytest.approx(-0.2)


def test_crossing_pair_on_a_collision_course_keeps_apart() -> None:
    start = np.array([[-3.0, 0.0, 1.0], [0.0, -3.0, 1.0]])
    target = np.array([[3.0, 0.0, 1.0], [0.0, 3.0, 1.0]])
    out = fly(start, target, np.array([0.35, 0.35]))
    assert out["min_sep"] > CFG.filter_distance + 0.5 * CFG.filter_margin
    assert out["changed"].all()
    assert (out["final_err"] < 0.05).all()  # both got there
    assert not out["infeasible"].any()


def test_unfiltered_pair_would_collide() -> None:
    """The same crossing without the filter: the test scenario is a real conflict."""
    start = np.array([[-3.0, 0.0, 1.0], [0.0, -3.0, 1.0]])
    target = np.array([[3.0, 0.0, 1.0], [0.0, 3.0, 1.0]])
    off = replace(CFG, filter_distance=1e-3, filter_margin=0.0, tracking_tau_s=0.0)
    out = fly(start, target, np.array([0.35, 0.35]), cfg=off)
    assert out["min_sep"] < 0.05


@pytest.mark.parametrize("planar", [False, True])
def test_head_on_pair_passes_keeping_right(planar: bool) -> None:
    start = np.array([[-3.0, 0.0, 1.0], [3.0, 0.0, 1.0]])
    target = np.array([[3.0, 0.0, 1.0], [-3.0, 0.0, 1.0]])
    out = fly(start, target, np.array([0.3, 0.3]), planar=planar)
    assert out["min_sep"] > CFG.filter_distance + 0.5 * CFG.filter_margin
    assert (out["final_err"] < 0.05).all()  # no deadlock
    tr = out["track"]
    k = int(np.argmin(np.abs(tr[:, 0, 0] - tr[:, 1, 0])))  # where they pass
    # drone 0 flies east: its right is south; drone 1 flies west: its right is north
    assert tr[k, 0, 1] < -0.05 and tr[k, 1, 1] > 0.05
    if planar:
        assert np.allclose(tr[:, :, 2], 1.0, atol=1e-6)


def test_head_on_pair_along_a_fence_wall_passes_inside_the_fence() -> None:
    # drone 0 flies east 5 cm from the southern wall: keeping right would take it through
    # the wall, so the filter's correction must stay within the fence's velocity box
    wall = -0.05
    fence = (np.array([-10.0, wall, 0.0]), np.array([10.0, 10.0, 5.0]))
    start = np.array([[-3.0, 0.0, 1.0], [3.0, 0.0, 1.0]])
    target = np.array([[3.0, 0.0, 1.0], [-3.0, 0.0, 1.0]])
    out = fly(start, target, np.array([0.3, 0.3]), planar=True, fence=fence, seconds=60.0)
    assert out["min_sep"] > CFG.filter_distance  # separation held
    assert out["track"][:, :, 1].min() > wall - 0.01  # and nobody left the fence
    assert (out["final_err"] < 0.05).all()  # no deadlock at the wall


def test_overtaking_pair_gets_past() -> None:
    start = np.array([[-4.0, 0.0, 1.0], [-2.5, 0.0, 1.0]])
    target = np.array([[4.0, 0.0, 1.0], [5.5, 0.0, 1.0]])
    out = fly(start, target, np.array([0.4, 0.15]), seconds=70.0)
    assert out["min_sep"] > CFG.filter_distance + 0.5 * CFG.filter_margin
    assert (out["final_err"] < 0.05).all()
    tr = out["track"]
    assert np.any(tr[:, 0, 0] > tr[:, 1, 0] + 0.3)  # the fast one went by


def test_urgent_drone_keeps_its_route() -> None:
    start = np.array([[-3.0, 0.0, 1.0], [3.0, 0.0, 1.0]])
    target = np.array([[3.0, 0.0, 1.0], [-3.0, 0.0, 1.0]])
    out = fly(start, target, np.array([0.3, 0.3]), urgency=np.array([0.0, 1.0]))
    tr = out["track"]
    assert np.abs(tr[:, 0, 1]).max() < 1e-6  # drone 0 (urgent) never left its line
    assert np.abs(tr[:, 1, 1]).max() > CFG.filter_distance  # drone 1 stepped aside
    assert out["min_sep"] > CFG.filter_distance + 0.5 * CFG.filter_margin
    assert (out["final_err"] < 0.05).all()


def test_classic_shares_equally() -> None:
    filt = SeparationFilter(CFG, planar=True)
    p = np.array([[-0.3, 0.0, 1.0], [0.3, 0.0, 1.0]])
    v = np.array([[0.3, 0.0, 0.0], [-0.3, 0.0, 0.0]])
    big = np.full(2, 5.0)
    res = filt(v, p, v, v, DT, np.ones(2, bool), np.zeros(2), -big, big)
    assert res.active.all()
    assert res.correction[0] == pytest.approx(res.correction[1], rel=1e-9)
    closing = -(res.v[0, 0] - res.v[1, 0])
    assert closing < 0.6 - 1e-3  # they brake


def test_static_obstacle_is_avoided_and_not_moved() -> None:
    start = np.array([[-3.0, 0.02, 1.0], [0.0, 0.0, 1.0]])
    target = np.array([[3.0, 0.02, 1.0], [0.0, 0.0, 1.0]])
    movable = np.array([True, False])
    out = fly(start, target, np.array([0.35, 0.0]), movable=movable)
    assert out["min_sep"] > CFG.filter_distance + 0.5 * CFG.filter_margin
    assert np.allclose(out["track"][:, 1], start[1])  # the obstacle stayed put
    assert out["final_err"][0] < 0.05
    assert not out["changed"][1]


def test_drone_boxed_in_by_many() -> None:
    """Twelve drones converge on one at the centre that wants to stay: nobody touches."""
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = np.column_stack([2.0 * np.cos(ang), 2.0 * np.sin(ang), np.ones(12)])
    start = np.vstack([[0.0, 0.0, 1.0], ring])
    target = np.vstack([[0.0, 0.0, 1.0], np.column_stack([-ring[:, :2], np.ones(12)])])
    speed = np.r_[0.0, np.full(12, 0.3)]
    out = fly(start, target, speed, seconds=80.0)
    assert out["min_sep"] > CFG.filter_distance
    assert (out["final_err"][1:] < 0.1).all()  # the ring turned into a roundabout and got out


def test_empty_set_flags_and_picks_least_bad() -> None:
    """Too close and closing fast (a link came back): no command within the limits is safe."""
    filt = SeparationFilter(CFG, planar=False)
    p = np.array([[-0.06, 0.0, 1.0], [0.06, 0.0, 1.0]])
    v = np.array([[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0]])
    big = np.full(2, 5.0)
    res = filt(v, p, v, v, DT, np.ones(2, bool), np.zeros(2), -big, big)
    assert res.infeasible.all()
    assert res.residual > 0.0
    # least bad: far less closing than wanted, the accel ball dropped to get there
    closing = -(res.v[0, 0] - res.v[1, 0])
    assert closing < 0.0 < 1.0
    assert np.hypot(res.v[:, 0], res.v[:, 1]).max() <= CFG.v_max + 1e-9


def test_output_stays_within_limits() -> None:
    rng = np.random.default_rng(3)
    n = 60
    filt = SeparationFilter(CFG, planar=False)
    p = np.column_stack([rng.uniform(0, 4, (n, 2)), rng.uniform(0.5, 1.5, n)])
    v = rng.normal(0, 0.3, (n, 3))
    lo, hi = np.full(n, -0.2), np.full(n, 0.3)
    prev = v + rng.normal(0, 0.02, (n, 3))
    prev[:, 2] = np.clip(prev[:, 2], lo, hi)  # the last command met the limits
    v_des = prev + rng.normal(0, 0.05, (n, 3))
    v_des[:, 2] = np.clip(v_des[:, 2], lo, hi)
    res = filt(v_des, p, v, prev, DT, np.ones(n, bool), rng.permutation(n).astype(float), lo, hi)
    assert res.constraints > 0 and res.active.any()
    assert np.hypot(res.v[:, 0], res.v[:, 1]).max() <= CFG.v_max + 1e-9
    assert (res.v[:, 2] >= lo - 1e-12).all() and (res.v[:, 2] <= hi + 1e-12).all()
    ok = ~res.infeasible
    reach = np.maximum(CFG.a_max * DT, np.linalg.norm(v_des - prev, axis=1))
    assert (np.linalg.norm(res.v - prev, axis=1)[ok] <= reach[ok] + 1e-9).all()
    assert np.allclose(res.v[~res.active], v_des[~res.active])


def test_age_widens_and_extrapolates() -> None:
    filt = SeparationFilter(CFG, planar=False)
    p = np.array([[-0.8, 0.0, 1.0], [0.8, 0.0, 1.0]])
    v = np.array([[0.3, 0.0, 0.0], [-0.3, 0.0, 0.0]])
    big = np.full(2, 5.0)
    args = (v, p, v, v, DT, np.ones(2, bool), np.zeros(2), -big, big)
    fresh = filt(*args)
    assert not fresh.active.any()  # 1.6 m apart: nothing to do yet
    stale = filt(*args, age=np.array([2.0, 2.0]))  # each has flown 0.6 m since its sample
    assert stale.active.all()
    assert age_inflation(np.array([0.0, 0.5]), CFG)[0] == 0.0
    assert age_inflation(np.array([0.5]), CFG)[0] == pytest.approx(0.5 * CFG.a_max * 0.25)


def test_unknown_position_is_ignored_unknown_velocity_widens() -> None:
    filt = SeparationFilter(CFG, planar=False)
    p = np.array([[-0.45, 0.0, 1.0], [0.0, 0.0, 1.0]])
    v = np.array([[0.2, 0.0, 0.0], [0.0, 0.0, 0.0]])
    big = np.full(2, 5.0)
    mov = np.array([True, False])
    base = filt(v, p, v, v, DT, mov, np.zeros(2), -big, big)
    blind = filt(v, np.array([p[0], [np.nan] * 3]), v, v, DT, mov, np.zeros(2), -big, big)
    assert not blind.active.any()
    v_unknown = v.copy()
    v_unknown[1] = np.nan
    wide = filt(v, p, v_unknown, v, DT, mov, np.zeros(2), -big, big)
    assert wide.correction[0] > base.correction[0]


def test_protected_distance_and_scaling() -> None:
    assert protected_distance(CFG) == pytest.approx(0.15 + 0.1 + 0.5 * 2.0 * 0.25**2)
    big = CFG.scaled(10.0, 2.0)
    assert big.filter_distance == pytest.approx(1.5)
    assert big.filter_margin == pytest.approx(1.0)
    assert big.filter_horizon_s == pytest.approx(CFG.filter_horizon_s * 5.0)
    assert big.tracking_tau_s == CFG.tracking_tau_s
    with pytest.raises(ValueError):
        replace(CFG, filter_urgent_share=0.7)
    with pytest.raises(ValueError):
        CFG.with_overrides({"filter_iterations": 0})
    assert CFG.with_overrides({"filter": False}).filter is False


def _two(method: str, cfg: LawConfig) -> FlockController:
    specs = [
        VehicleSpec(1, "water", 50.0, np.array([-1.0, 0.0, 1.0]), np.array([[3.0, 0, 1.0]]), 0.3),
        VehicleSpec(2, "food", 50.0, np.array([1.0, 0.0, 1.0]), np.array([[-3.0, 0, 1.0]]), 0.3),
    ]
    return FlockController(method, specs, {"water": 1, "food": 3}, cfg)


@pytest.mark.parametrize("method", ["classic", "priority"])
def test_controller_reports_the_filter(method: str) -> None:
    x = 0.32 if method == "priority" else 0.26  # the classic law brakes harder by itself
    p = np.array([[-x, 0.0, 1.0], [x, 0.0, 1.0]])  # closing too fast for their distance
    v = np.array([[0.3, 0.0, 0.0], [-0.3, 0.0, 0.0]])
    bat = np.array([50.0, 50.0])
    on = _two(method, CFG).step(0.0, DT, p, v, bat)
    off = _two(method, replace(CFG, filter=False)).step(0.0, DT, p, v, bat)
    assert "filter_active" not in off.diag
    assert on.diag["filter_active"].all() if method == "classic" else on.diag["filter_active"][1]
    assert on.diag["filter_infeasible"].shape == (2,)
    assert on.diag["filter_correction"].max() > 0
    closing_on = on.v_cmd[0, 0] - on.v_cmd[1, 0]
    closing_off = off.v_cmd[0, 0] - off.v_cmd[1, 0]
    assert closing_on < closing_off
    if method == "priority":  # the water drone keeps what the law gave it
        assert np.allclose(on.v_cmd[0], off.v_cmd[0])
