"""Each term of both flocking laws against values worked out by hand for 2-4 drones."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gcs.control import FlockController, LawConfig, Status
from gcs.control.flocking import (
    alignment,
    cohesion,
    edge_fade,
    flock_means,
    keep_right,
    separation_unit,
    terminal_fade,
)
from gcs.control.neighbors import NeighborSearch, dense_pairs
from gcs.control.priority import (
    adjustment_fa,
    dynamic_gains,
    neighbour_counts,
    priority_order,
    separation_inverse_square,
    vertical_escape,
    yield_pairs,
)
from gcs.frames import Origin
from gcs.scenario.loading import load_scenario
from gcs.scenario.model import Scenario, VehicleSpec

ROOT = Path(__file__).resolve().parents[2]
CFG = LawConfig()


def test_alignment_pulls_toward_mean_velocity() -> None:
    p = np.zeros((3, 3))
    v = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 0]])
    pairs = dense_pairs(p + np.arange(3)[:, None] * 10.0, CFG.cutoff)
    v_avg, _ = flock_means(p, v, np.ones(3, bool), pairs, CFG)
    np.testing.assert_allclose(v_avg[0], [1 / 3, 1 / 3, 0])
    # k1 = 0.5, dt = 0.1: drone 0 gets 0.5 * (1/3 - 1, 1/3, 0) * 0.1
    out = alignment(v_avg, v, 0.5, 0.1)
    np.testing.assert_allclose(out[0], [-1 / 30, 1 / 60, 0.0])
    np.testing.assert_allclose(out[2], [1 / 60, 1 / 60, 0.0])


def test_cohesion_pulls_toward_centre_of_mass() -> None:
    p = np.array([[0.0, 0, 0], [3.0, 0, 0], [0, 3.0, 0]])
    v = np.zeros((3, 3))
    _, p_cm = flock_means(p, v, np.ones(3, bool), dense_pairs(p, CFG.cutoff), CFG)
    np.testing.assert_allclose(p_cm[1], [1.0, 1.0, 0.0])
    # k2 = 0.2, dt = 0.5: drone 1 gets 0.2 * (1 - 3, 1 - 0, 0) * 0.5
    np.testing.assert_allclose(cohesion(p_cm, p, 0.2, 0.5)[1], [-0.2, 0.1, 0.0])


def test_local_flock_scope_uses_only_near_drones() -> None:
    cfg = LawConfig(flock_scope="local")
    p = np.array([[0.0, 0, 0], [1.0, 0, 0], [50.0, 0, 0]])
    v = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 5.0]])
    v_avg, p_cm = flock_means(p, v, np.ones(3, bool), dense_pairs(p, cfg.cutoff), cfg)
    np.testing.assert_allclose(v_avg[0], [0.5, 0.5, 0.0])  # drone 2 is far away
    np.testing.assert_allclose(p_cm[0], [0.5, 0.0, 0.0])
    np.testing.assert_allclose(p_cm[2], [50.0, 0.0, 0.0])  # alone: its own position


def test_classic_separation_sums_unit_vectors() -> None:
    # drone 0 at the origin, neighbours at (3, 4, 0) (d = 5) and (-1, 0, 0) (d = 1)
    diff = np.array([[-3.0, -4.0, 0.0], [1.0, 0.0, 0.0]])
    d = np.array([5.0, 1.0])
    sep = separation_unit(np.array([0, 0]), diff, d, 3)
    np.testing.assert_allclose(sep[0], [-0.6 + 1.0, -0.8, 0.0])
    np.testing.assert_allclose(sep[1:], 0.0)


def test_classic_separation_fades_in_at_the_radius() -> None:
    d = np.array([0.2, 0.7, 0.85, 1.0, 1.2])
    np.testing.assert_allclose(edge_fade(d, 1.0, 0.3), [1.0, 1.0, 0.5, 0.0, 0.0])
    # two neighbours 0.2 m (full push) and 0.85 m away (half push), both along +x
    diff = np.array([[0.2, 0.0, 0.0], [0.85, 0.0, 0.0]])
    w = edge_fade(np.array([0.2, 0.85]), 1.0, 0.3)
    np.testing.assert_allclose(
        separation_unit(np.array([0, 0]), diff, diff[:, 0], 1, w)[0], [1.5, 0, 0]
    )


def test_flock_pull_fades_out_on_the_target() -> None:
    np.testing.assert_allclose(terminal_fade(np.array([0.0, 0.25, 0.5, 3.0]), 0.5), [0, 0.5, 1, 1])


def test_priority_separation_is_inverse_square() -> None:
    diff = np.array([[-3.0, -4.0, 0.0], [1.0, 0.0, 0.0]])
    d = np.array([5.0, 1.0])
    sep = separation_inverse_square(np.array([0, 0]), diff, d, 2)
    # (-3, -4, 0) / 125 + (1, 0, 0) / 1
    np.testing.assert_allclose(sep[0], [1.0 - 0.024, -0.032, 0.0])


def test_neighbour_counts_and_dynamic_gains() -> None:
    # drone 0 at the origin; neighbours at 0.3 and 0.5 (close < 0.6), 0.8 and 1.0 (far < 1.2),
    # 2.0 (neither); the neighbours are spread on different axes so they are far from each other
    p = np.array(
        [[0, 0, 0], [0.3, 0, 0], [0, 0.5, 0], [-0.8, 0, 0], [0, -1.0, 0], [0, 0, 2.0]], float
    )
    n_close, n_far = neighbour_counts(dense_pairs(p, CFG.cutoff), 6, CFG)
    assert (n_close[0], n_far[0]) == (2, 2)
    cfg = LawConfig(k1=0.1, k2=0.01, k3=0.05, a1=0.5, a2=0.25, a3=0.1)
    k1p, k2p, k3p = dynamic_gains(np.array([2.0, 0.0]), np.array([3.0, 20.0]), cfg)
    np.testing.assert_allclose(k1p, [0.1 / 2.0, 0.1])  # k1 / (1 + 0.5 * 2)
    np.testing.assert_allclose(k2p, [0.01 / 1.5, 0.01])  # k2 / (1 + 0.25 * 2)
    np.testing.assert_allclose(k3p, [0.05 * 0.7, 0.0])  # k3 max(0, 1 - 0.1 N_far)


def test_adjustment_fa() -> None:
    cfg = LawConfig(fa_lambda=0.5, fa_amp=1.0, fa_steep=4.0, fa_mid=0.5, fa_density=0.5)
    rho = np.array([math.e - 1.0, 0.0])  # log(1 + rho) = 1 and 0
    fa = adjustment_fa(0.05, np.array([0.5, 1e6]), rho, cfg)
    # at d = D the sigmoid is 1/2: (1 + 1 * 0.5); far away it is 1: (1 + 1)
    assert fa[0] == pytest.approx(math.exp(-0.025) * 1.5 * 1.5)  # density: 1 + 0.5 * 1
    assert fa[1] == pytest.approx(math.exp(-0.025) * 2.0 * 1.0)


def test_priority_order_with_ties() -> None:
    rank = np.array([3, 1, 3, 3])
    battery = np.array([30.4, 90.0, 30.0, 10.0])
    sysid = np.array([4, 2, 1, 3])
    order, pos = priority_order(rank, battery, sysid, bucket_pct=1.0)
    # rank 1 first; then the lowest battery; 30.4 % and 30.0 % share a bucket: sysid 1 first
    assert order.tolist() == [1, 3, 2, 0]
    assert pos.tolist() == [3, 0, 2, 1]
    order_fine, _ = priority_order(rank, battery, sysid, bucket_pct=0.1)
    assert order_fine.tolist() == [1, 3, 2, 0]
    battery2 = battery.copy()
    battery2[0] = 29.0  # drops below the other rank-3 drone with 30 %
    assert priority_order(rank, battery2, sysid)[0].tolist() == [1, 3, 0, 2]


def test_paper_priority_order() -> None:
    sc = load_scenario(ROOT / "missions" / "paper-scenario-1")
    rank = np.array([sc.rank_of(v.mission) for v in sc.vehicles])
    battery = np.array([v.battery_pct for v in sc.vehicles])
    sysid = np.array([v.sysid for v in sc.vehicles])
    order, _ = priority_order(rank, battery, sysid)
    # water, medicine, then clothes 10 %, food 30 %, monitoring 40 %
    assert sysid[order].tolist() == [3, 4, 1, 2, 5]


def test_yield_sets_follow_the_order_and_obstacles() -> None:
    p = np.array([[0.0, 0, 0], [0.5, 0, 0], [1.0 - 1e-9, 0, 0]])
    pairs = dense_pairs(p, CFG.cutoff)
    pos = np.array([2, 0, 1])  # drone 1 most important, then 2, then 0
    every = pairs.d < CFG.r_avoid
    flying = np.ones(3, bool)
    y, lead, diff, _ = yield_pairs(pairs, pos, ~flying, flying, every)
    got = sorted(zip(y.tolist(), lead.tolist(), strict=True))
    assert got == [(0, 1), (0, 2), (2, 1)]  # drone 1 yields to nobody
    for k in range(len(y)):
        np.testing.assert_allclose(diff[k], p[y[k]] - p[lead[k]])
    # drone 0 landed: it is an obstacle everyone yields to, and it yields to nobody
    flying = np.array([False, True, True])
    y, lead, _, _ = yield_pairs(pairs, pos, ~flying, flying, every)
    assert sorted(zip(y.tolist(), lead.tolist(), strict=True)) == [(1, 0), (2, 0), (2, 1)]


def test_keep_right_sidestep() -> None:
    north = np.array([[0.0, 1.0, 0.0]] * 4)
    r = math.sqrt(0.5)
    sep = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [-r, -r, 0], [r, -r, 0]])
    out = keep_right(sep, north, ratio=1.0, head_on_deg=60.0)
    np.testing.assert_allclose(out[0], [1.0, 0.0, 0.0])  # straight back: full step east
    np.testing.assert_allclose(out[1], 0.0)  # push beside the route: nothing to add
    fade = (r - 0.5) / 0.5  # 45 deg from straight back, faded over 60 deg
    # neighbour ahead-right (push leans west): step further west, away from it
    np.testing.assert_allclose(out[2], [-fade * r, 0.0, 0.0])
    np.testing.assert_allclose(out[3], [fade * r, 0.0, 0.0])  # ahead-left: step east


def test_vertical_escape_rule() -> None:
    cfg = LawConfig(vertical_ratio=1.0, level_eps=0.15, alt_max=120.0)
    z = np.array([1.0, 1.0])
    # level pair, horizontal gap 0.5: the yielder climbs with 0.5 / 0.5^3 = 4
    up = vertical_escape(np.array([0]), np.array([[-0.5, 0, 0]]), np.array([0.5]), z, 2, cfg)
    assert up[0] == pytest.approx(4.0) and up[1] == 0.0
    # yielder 0.3 m below the leader: it moves further down, 0.4 / 0.5^3 = 3.2
    down = vertical_escape(np.array([0]), np.array([[-0.4, 0, -0.3]]), np.array([0.5]), z, 2, cfg)
    assert down[0] == pytest.approx(-3.2)
    # level but near the ceiling: descend instead
    low_ceiling = LawConfig(alt_max=1.2, climb_margin=0.5)
    near = vertical_escape(
        np.array([0]), np.array([[-0.5, 0, 0]]), np.array([0.5]), z, 2, low_ceiling
    )
    assert near[0] == pytest.approx(-4.0)


def _spec(sysid: int, mission: str, battery: float, start, target, speed=0.3) -> VehicleSpec:
    return VehicleSpec(
        sysid, mission, battery, np.array(start, float), np.array([target], float), speed
    )


def test_controller_step_priority_by_hand() -> None:
    """One tick: the leader flies its route untouched, the yielder gets exactly eq. 3.
    (The law alone: the separation filter after it has its own tests.)"""
    cfg = LawConfig(a_max=100.0, filter=False)
    specs = [
        _spec(1, "water", 50.0, [0, 0, 1.0], [10, 0, 1.0]),
        _spec(2, "food", 50.0, [0.3, 0.2, 1.0], [0.3, 10.0, 1.0]),
    ]
    ctrl = FlockController("priority", specs, {"water": 1, "food": 3}, cfg)
    p = np.array([s.start for s in specs])
    v = np.zeros((2, 3))
    dt = 0.05
    cmd = ctrl.step(0.0, dt, p, v, np.array([50.0, 50.0]), np.zeros(2, int))
    assert cmd.yielding.tolist() == [False, True]
    assert cmd.yield_to(1) == [0] and cmd.yield_to(0) == []
    assert cmd.priority_order.tolist() == [0, 1]
    np.testing.assert_allclose(cmd.v_cmd[0], [0.3, 0.0, 0.0])  # route only, no flocking

    d = math.hypot(0.3, 0.2)  # 0.3606 < r_hold: yields although nobody moves yet
    n_close = 1.0
    k2p = cfg.k2 / (1 + cfg.a2 * n_close)
    k3p = cfg.k3 * (1 - cfg.a3 * 0.0)
    d_target = math.hypot(0.0, 9.8)
    fa = (
        math.exp(-cfg.fa_lambda * dt)
        * (1 + cfg.fa_amp / (1 + math.exp(-cfg.fa_steep * (d_target - cfg.fa_mid))))
        * (1 + cfg.fa_density * math.log(1 + 1.0))
    )
    rel = np.array([0.3, 0.2, 0.0])
    sep = rel / d**3
    sep[2] += cfg.vertical_ratio * d / d**3  # level pair: the yielder climbs
    # the push (+x, +y) does not oppose the north-bound route: no keep-right sidestep
    p_cm = p.mean(axis=0)
    coh = k2p * (p_cm - p[1]) * dt
    expected_dv = fa * (coh + k3p * sep * dt)
    np.testing.assert_allclose(cmd.diag["u"][1], expected_dv, rtol=1e-9)
    np.testing.assert_allclose(cmd.diag["u"][0], 0.0)


def test_controller_statuses_and_live_ranks() -> None:
    specs = [
        _spec(1, "food", 50.0, [0, 0, 1.0], [10, 0, 1.0]),
        _spec(2, "water", 50.0, [0.3, 0.0, 1.0], [0.3, 10.0, 1.0]),
    ]
    ctrl = FlockController("priority", specs, {"water": 1, "food": 3}, LawConfig())
    p = np.array([s.start for s in specs])
    status = np.array([Status.ACTIVE, Status.LOST])
    cmd = ctrl.step(0.0, 0.05, p, np.zeros((2, 3)), np.array([50.0, 50.0]), status)
    assert cmd.commanded.tolist() == [True, False]
    np.testing.assert_allclose(cmd.v_cmd[1], 0.0)  # a lost vehicle gets no command
    assert cmd.yield_to(0) == [1]  # ...and is an obstacle drone 1 must avoid
    ctrl.set_ranks({"water": 3, "food": 1})
    cmd = ctrl.step(0.05, 0.05, p, np.zeros((2, 3)), np.array([50.0, 50.0]))
    assert cmd.yield_to(1) == [0] and cmd.priority_order.tolist() == [0, 1]
    with pytest.raises(ValueError, match="water"):
        ctrl.set_ranks({"food": 1})
    # unknown position (NaN): not commanded, not a neighbour of anyone
    p_nan = p.copy()
    p_nan[1] = np.nan
    cmd = ctrl.step(0.1, 0.05, p_nan, np.zeros((2, 3)), np.array([50.0, 50.0]))
    assert cmd.commanded.tolist() == [True, False] and not cmd.yielding.any()
    assert np.isfinite(cmd.v_cmd).all()


def test_config_overrides_are_checked() -> None:
    cfg = LawConfig().with_overrides({"k3": 0.1, "r_avoid": 2})
    assert cfg.k3 == 0.1 and cfg.r_avoid == 2.0 and isinstance(cfg.r_avoid, float)
    with pytest.raises(ValueError, match="unknown law constant 'k4'"):
        LawConfig().with_overrides({"k4": 1.0})
    with pytest.raises(ValueError, match="must be a number"):
        LawConfig().with_overrides({"k1": "fast"})
    with pytest.raises(ValueError, match="true or false"):
        LawConfig().with_overrides({"yield_only_closing": 1})
    with pytest.raises(ValueError, match="flock_scope"):
        LawConfig().with_overrides({"flock_scope": "everywhere"})
    assert LawConfig().with_overrides({"flock_scope": "local"}).flock_scope == "local"
    with pytest.raises(ValueError, match="r_hard"):
        LawConfig(r_hard=2.0, r_avoid=1.0)
    with pytest.raises(ValueError, match="finite"):
        LawConfig(k1=float("nan"))


def test_verlet_list_finds_exactly_the_dense_pairs() -> None:
    rng = np.random.default_rng(7)
    p = rng.uniform(0, 12.0, (400, 3))
    search = NeighborSearch(cutoff=1.2, skin=0.4, threshold=50)
    for tick in range(30):
        p = p + rng.normal(0, 0.03, p.shape)  # ~ 1 m/s noise steps: forces rebuilds
        got = search.pairs(p)
        ref = dense_pairs(p, 1.2)
        key_got = set(zip(got.i.tolist(), got.j.tolist(), strict=True))
        key_ref = set(zip(ref.i.tolist(), ref.j.tolist(), strict=True))
        assert key_got == key_ref, f"tick {tick}"
    assert 1 < search.rebuilds < 30  # reused between rebuilds, rebuilt when needed


def test_scenario_object_direct() -> None:
    """The controller runs on a Scenario built in code (no file), e.g. from the live GCS."""
    specs = [_spec(1, "food", 50.0, [0, 0, 1.0], [2, 0, 0.0])]
    sc = Scenario("one", Path("."), Origin(47.0, 8.0, 400.0), 0.15, 0.5, specs, {"food": 3})
    ctrl = FlockController("classic", sc.vehicles, sc.ranks)
    cmd = ctrl.step(0.0, 0.05, np.array([[0, 0, 1.0]]), np.zeros((1, 3)), np.array([50.0]))
    assert cmd.v_cmd[0, 0] > 0 and not cmd.yielding.any()
    with pytest.raises(ValueError, match="unknown method"):
        FlockController("boids", sc.vehicles, sc.ranks)


@pytest.mark.parametrize("height_error_m", [-0.3, 0.0, 0.3])
def test_a_drone_hovering_over_its_ground_target_arrives_whatever_its_height_error(
    height_error_m: float,
) -> None:
    """Arrival is measured to the point the law holds a drone at (``target_clearance`` above a
    ground target), so a GPS/baro height error of 0.3 m cannot keep a drone 0.5 m from that
    point from arriving (measured to the ground point it would be 1.87 m > 1.8 m away)."""
    from gcs.control.route import RouteTracker, arrival_points

    cfg = LawConfig(target_clearance=1.5, arrival_radius=1.8)
    target = np.array([0.0, 0.0, 0.0])
    route = RouteTracker([np.array([[20.0, 0.0, 5.0], target])], np.array([2.5]))
    assert arrival_points(target[None, :], cfg)[0] == pytest.approx([0.0, 0.0, 1.5])
    p = np.array([[0.5, 0.0, 1.5 + height_error_m]])
    route.update(p, cfg, np.array([True]))
    assert route.arrived[0]
    # far from it a drone has not arrived, however low it flies
    far = RouteTracker([np.array([[20.0, 0.0, 5.0], target])], np.array([2.5]))
    far.update(np.array([[2.0, 0.0, 0.2]]), cfg, np.array([True]))
    assert not far.arrived[0]
