"""Position targets for position + velocity setpoints (gcs.swarm.position_targets), against a
plant that flies as PX4's position loop does: velocity = gain x (target - estimate) +
feed-forward, tracked on a velocity estimate that reads ``bias`` high."""

from __future__ import annotations

import numpy as np

from gcs.swarm.position_targets import (
    LEAD_TIME_S,
    MAX_LEAD_XY_M,
    MAX_LEAD_Z_M,
    REST_LEAD_XY_M,
    PositionTargets,
    clamp_targets_to_fence,
)

DT = 0.05
GAIN = 0.95  # PX4's MPC_XY_P


def fly(
    seconds: float,
    v_cmd: tuple[float, float, float],
    bias: tuple[float, float, float] = (0.0, 0.0, 0.0),
    position_velocity: bool = True,
    clock_rate: float = 1.0,
    stuck: bool = False,
) -> tuple[np.ndarray, PositionTargets, list[np.ndarray]]:
    """One vehicle for ``seconds`` of our time; returns its true position, the targets and
    every lead (target - position) sent."""
    targets = PositionTargets(1)
    p = np.zeros(3)
    b = np.array(bias)
    v_ff = np.array([v_cmd])
    leads = []
    for k in range(round(seconds / DT)):
        now = k * DT
        v_est = np.zeros((1, 3)) if stuck else None
        ref = targets.update(
            now,
            DT,
            np.array([position_velocity]),
            v_ff,
            p[None, :].copy(),
            v_est if v_est is not None else v_ff,
            np.array([now * clock_rate]),
        )
        if stuck:
            leads.append(ref[0] - p)
            continue
        wanted = v_ff[0].copy()
        if position_velocity:
            leads.append(ref[0] - p)
            wanted = wanted + GAIN * (ref[0] - p)
        p = p + (wanted - b) * DT * clock_rate  # the loop tracks the biased estimate
    return p, targets, leads


def test_a_biased_estimate_still_flies_the_commanded_distance() -> None:
    bias = (0.3, -0.2, 0.0)
    p_pv, _, leads = fly(30.0, (1.0, 0.5, 0.0), bias)
    p_v, _, _ = fly(30.0, (1.0, 0.5, 0.0), bias, position_velocity=False)
    wanted = np.array([30.0, 15.0, 0.0])
    # position + velocity: behind by the steady lead bias / gain only (~0.38 m)
    assert np.linalg.norm(p_pv - wanted) < 0.5, p_pv
    # velocity only: off by bias x time (10.8 m)
    assert np.linalg.norm(p_v - wanted) > 10.0, p_v
    assert max(np.hypot(*lead[:2]) for lead in leads) <= REST_LEAD_XY_M + LEAD_TIME_S * 1.2


def test_the_lead_is_bounded_when_the_vehicle_does_not_follow() -> None:
    # 2 m/s: the rest lead plus 0.5 s of it, 1.5 m
    _, _, leads = fly(10.0, (2.0, 0.0, -1.0), stuck=True)
    assert abs(np.hypot(*leads[-1][:2]) - (REST_LEAD_XY_M + LEAD_TIME_S * 2.0)) < 1e-6
    assert abs(leads[-1][2]) <= MAX_LEAD_Z_M + 1e-9
    # 10 m/s: never past the cap
    _, _, fast = fly(10.0, (10.0, 0.0, -5.0), stuck=True)
    assert abs(np.hypot(*fast[-1][:2]) - MAX_LEAD_XY_M) < 1e-6
    assert abs(abs(fast[-1][2]) - MAX_LEAD_Z_M) < 1e-6


def test_a_braking_vehicle_is_not_pulled_on() -> None:
    """Far behind at 2 m/s, then told to stop: within a second the target is back within the
    rest lead of the vehicle."""
    targets = PositionTargets(1)
    mask, p = np.array([True]), np.zeros((1, 3))
    for k in range(100):
        v = np.array([[2.0, 0.0, 0.0]]) if k < 60 else np.zeros((1, 3))
        ref = targets.update(k * DT, DT, mask, v, p, v * 0, np.array([k * DT]))
    assert np.hypot(*(ref[0] - p[0])[:2]) <= REST_LEAD_XY_M + 0.05


def test_a_slow_vehicle_clock_is_led_in_its_own_time() -> None:
    p, targets, _ = fly(20.0, (1.0, 0.0, 0.0), clock_rate=0.8)
    assert abs(targets.rate[0] - 0.8) < 0.02
    # 16 s of vehicle time at 1 m/s, not 20 m
    assert abs(p[0] - 16.0) < 0.6, p


def test_an_estimator_reset_moves_the_target_with_the_estimate() -> None:
    targets = PositionTargets(1)
    mask, v = np.array([True]), np.array([[1.0, 0.0, 0.0]])
    p = np.zeros((1, 3))
    for k in range(10):
        ref = targets.update(k * DT, DT, mask, v, p, v, np.array([k * DT]))
        p = p + v * DT
    lead = ref[0] - (p[0] - v[0] * DT)
    jumped = p + np.array([[5.0, -3.0, 0.0]])
    after = targets.update(10 * DT, DT, mask, v, jumped, v, np.array([10 * DT]))
    v_after = targets.v_ref
    assert targets.resets[0] == 1
    assert np.allclose(after[0] - jumped[0], lead + v_after[0] * DT, atol=1e-9)


def test_a_vehicle_not_steered_is_anchored_again_where_it_is() -> None:
    targets = PositionTargets(2)
    v = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    p = np.array([[0.0, 0.0, 0.0], [10.0, 10.0, -5.0]])
    both = np.array([True, True])
    for k in range(20):
        targets.update(k * DT, DT, both, v, p, v * 0, np.array([k * DT] * 2))
    out = targets.update(1.0, DT, np.array([True, False]), v, p, v * 0, np.array([1.0] * 2))
    assert np.isnan(out[1]).all() and np.isfinite(out[0]).all()
    moved = p[1] + np.array([3.0, 0.0, 0.0])
    at = np.array([p[0], moved])
    back = targets.update(1.05, DT, both, v, at, v * 0, np.array([1.05] * 2))
    v_back = targets.v_ref
    # anchored on the vehicle, at the velocity it reports (0), which starts towards the law's
    assert np.allclose(back[1], moved + v_back[1] * DT)
    assert 0 < v_back[1, 1] < v[1, 1]
    # no local position: no target (velocity only)
    none = targets.update(1.1, DT, both, v, np.full((2, 3), np.nan), v, np.array([1.1] * 2))
    assert np.isnan(none).all()


def test_the_target_moves_as_a_vehicle_with_the_planned_tracking_lag() -> None:
    """A step of the law's velocity is followed through the lag: after one time constant the
    feed-forward has 63 % of it, and the target has not jumped ahead of such a vehicle."""
    targets = PositionTargets(1, tau_s=0.25)
    mask, v = np.array([True]), np.array([[2.0, 0.0, 0.0]])
    p = np.zeros((1, 3))
    for k in range(5):  # 0.25 s
        ref = targets.update(k * DT, DT, mask, v, p, v * 0, np.array([k * DT]))
    assert abs(targets.v_ref[0, 0] - 2.0 * (1 - np.exp(-1))) < 0.01
    lagged = 2.0 * (0.25 - 0.25 * (1 - np.exp(-1)))  # the lagged vehicle's distance by then
    assert abs(ref[0, 0] - lagged) < 0.05


def test_a_target_outside_the_fence_is_moved_inside_in_the_vehicles_own_frame() -> None:
    """Fence 0..10 m east/north, 0..5 m up (shared ENU); vehicle 0's home is at (2, 3, 0)
    shared and (1, -1, 0.5) in its local NED (EKF origin elsewhere); vehicle 1's home unknown."""
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([10.0, 10.0, 5.0])
    home_enu = np.array([[2.0, 3.0, 0.0], [np.nan, np.nan, np.nan]])
    home_local = np.array([[1.0, -1.0, 0.5], [0.0, 0.0, 0.0]])
    # vehicle 0 target: 12 m north, 3 m west, 7 m up of the shared origin, in its local NED
    shared = np.array([-3.0, 12.0, 7.0])
    local = np.array([shared[1] - 3.0 + 1.0, shared[0] - 2.0 - 1.0, -shared[2] + 0.5])
    targets = np.array([local, [50.0, 50.0, -50.0]])
    out = clamp_targets_to_fence(targets, lo, hi, home_enu, home_local)
    back = np.array([out[0, 1] + 2.0 + 1.0, out[0, 0] + 3.0 - 1.0, -(out[0, 2] - 0.5)])
    assert np.allclose(back, [0.0, 10.0, 5.0])  # east 0, north 10, up 5: on the fence
    assert np.allclose(out[1], [50.0, 50.0, -50.0])  # home unknown: left alone
