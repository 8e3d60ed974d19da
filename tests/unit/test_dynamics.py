"""The shared vehicle model: lag, limits, ground contact and battery drain."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_base.dynamics import Fleet, VehicleModel


def fly(fleet: Fleet, v_cmd, seconds: float, dt: float = 0.005) -> None:
    fleet.set_velocity(np.asarray(v_cmd, float))
    for _ in range(round(seconds / dt)):
        fleet.step(dt)


def test_first_order_lag_then_steady_speed() -> None:
    model = VehicleModel(tau_xy_s=0.25, max_accel_xy_mps2=100.0)
    fleet = Fleet(np.array([[0.0, 0.0, 5.0]]), model=model)
    fleet.motors_on[:] = True
    fly(fleet, [[1.0, 0.0, 0.0]], 0.25)
    # one time constant: 1 - 1/e of the step (discrete Euler, 5 ms steps)
    assert fleet.v[0, 0] == pytest.approx(1.0 - math.exp(-1.0), abs=0.01)
    fly(fleet, [[1.0, 0.0, 0.0]], 3.0)
    assert fleet.v[0, 0] == pytest.approx(1.0, abs=1e-3)


def test_acceleration_and_speed_limits() -> None:
    model = VehicleModel(max_accel_xy_mps2=2.0, max_speed_xy_mps=5.0, max_climb_mps=1.0)
    fleet = Fleet(np.array([[0.0, 0.0, 5.0]]), model=model)
    fleet.motors_on[:] = True
    fly(fleet, [[30.0, 0.0, 10.0]], 0.5)
    assert fleet.v[0, 0] == pytest.approx(1.0, abs=0.02)  # 2 m/s^2 for 0.5 s
    fly(fleet, [[30.0, 0.0, 10.0]], 10.0)
    assert fleet.v[0, 0] == pytest.approx(5.0, abs=1e-3)
    assert fleet.v[0, 2] == pytest.approx(1.0, abs=1e-3)


def test_ground_stops_descent_and_motors_off_means_no_motion() -> None:
    fleet = Fleet(np.array([[0.0, 0.0, 0.3], [5.0, 0.0, 0.0]]))
    fleet.motors_on[:] = [True, False]
    fly(fleet, [[0.0, 0.0, -1.0], [1.0, 0.0, 1.0]], 3.0)
    assert fleet.p[0, 2] == pytest.approx(0.0)
    assert fleet.on_ground.tolist() == [True, True]
    np.testing.assert_allclose(fleet.p[1], [5.0, 0.0, 0.0])  # motors off: it stays put


def test_battery_drains_with_hover_and_speed() -> None:
    model = VehicleModel(drain_hover_pct_s=0.1, drain_speed_pct_s_per_mps=0.05)
    fleet = Fleet(np.array([[0.0, 0, 5.0], [0.0, 10.0, 5.0], [0, 20.0, 0]]), model=model)
    fleet.battery[:] = 50.0
    fleet.motors_on[:] = [True, True, False]
    fleet.set_velocity(np.array([[0.0, 0, 0], [2.0, 0, 0], [0, 0, 0]]))
    fleet.v[1] = (2.0, 0.0, 0.0)  # already cruising
    for _ in range(1000):
        fleet.step(0.01)
    assert fleet.battery[0] == pytest.approx(50.0 - 0.1 * 10.0)
    assert fleet.battery[1] == pytest.approx(50.0 - (0.1 + 0.05 * 2.0) * 10.0, abs=1e-6)
    assert fleet.battery[2] == 50.0  # on the ground with motors off: no drain
