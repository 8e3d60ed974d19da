"""Vehicle profiles: the velocity-loop model, and the PX4 profile against a real recording.

The recording (tests/data/px4-sih-steps.json) is ``benchmarks/step_response.py --autopilot
px4`` on PX4 1.15 SITL (SIH), downsampled to 10 Hz: velocity steps of +-0.5 ... +-3 m/s north
and +-0.5, +-1 m/s vertical, 8 s each. The profile must reproduce it much better than the
point-mass default does, or ``gcs simulate --vehicle-model px4-sih`` predicts nothing.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from swarm_base.dynamics import Fleet, VehicleModel, VelocityLoop
from swarm_base.vehicle_models import MODEL_NAMES, PX4_SIH, replay_setpoints, vehicle_model

DATA = Path(__file__).resolve().parents[1] / "data"


def fly(fleet: Fleet, v_cmd: list[list[float]], seconds: float, dt: float = 0.002) -> None:
    fleet.set_velocity(np.asarray(v_cmd, float))
    for _ in range(round(seconds / dt)):
        fleet.step(dt)


def test_point_mass_profile_is_the_default_model() -> None:
    assert vehicle_model("point-mass") == VehicleModel()
    assert vehicle_model("point-mass").loop is None
    assert set(MODEL_NAMES) >= {"point-mass", "px4-sih"}
    with pytest.raises(ValueError, match="known: point-mass"):
        vehicle_model("gazebo")


def test_loop_follows_the_closed_loop_transfer_function() -> None:
    """Small steps (no limit reached): the Fleet's horizontal velocity is the step response of
    (kp s + ki) / ((1 + kd) s^2 + (kp + c) s + ki) with c the drag, the thrust lag ~0."""
    loop = VelocityLoop(
        kp_xy=1.8,
        ki_xy=0.4,
        kd_xy=0.2,
        kp_z=4.0,
        ki_z=2.0,
        kd_z=0.0,
        drag_xy_per_s=1.0,
        drag_z_per_s=1.0,
        tau_accel_xy_s=1e-6,
        tau_accel_z_s=1e-6,
    )
    fleet = Fleet(np.array([[0.0, 0.0, 50.0]]), model=VehicleModel(loop=loop))
    fleet.motors_on[:] = True
    kp, ki, kd, c = 1.8, 0.4, 0.2, 1.0
    sys_tf = signal.lti([kp, ki], [1.0 + kd, kp + c, ki])
    t = np.array([0.5, 1.0, 3.0, 6.0, 12.0])
    grid = np.linspace(0.0, 12.0, 24001)
    _, resp = signal.step(sys_tf, T=grid)
    expect = np.interp(t, grid, resp)
    got = []
    done = 0.0
    for ti in t:
        fly(fleet, [[1.0, 0.0, 0.0]], ti - done, dt=0.0005)
        done = ti
        got.append(fleet.v[0, 0])
    np.testing.assert_allclose(got, expect, atol=0.01)
    # the slow pole: well short of the setpoint after 3 s, there after a long wait
    assert got[2] < 0.9
    fly(fleet, [[1.0, 0.0, 0.0]], 40.0, dt=0.005)
    assert fleet.v[0, 0] == pytest.approx(1.0, abs=0.005)


def test_loop_limits_tilt_and_resets_on_the_ground() -> None:
    model = VehicleModel(max_accel_xy_mps2=3.0, loop=PX4_SIH.loop)
    fleet = Fleet(np.array([[0.0, 0.0, 50.0], [5.0, 0.0, 0.0]]), model=model)
    fleet.motors_on[:] = [True, False]
    v_before = fleet.v.copy()
    fleet.set_velocity(np.array([[9.0, 9.0, 0.0], [1.0, 1.0, 1.0]]))
    for _ in range(100):
        fleet.step(0.005)
        v_before, dv = fleet.v.copy(), (fleet.v - v_before) / 0.005
        assert np.hypot(dv[0, 0], dv[0, 1]) <= 3.0 + 1e-9  # demand limited, drag only slows
    assert fleet.v[0, 0] > 0.5 and fleet.v[0, 0] == pytest.approx(fleet.v[0, 1])
    np.testing.assert_allclose(fleet.p[1], [5.0, 0.0, 0.0])  # motors off: stays, no windup
    assert not fleet.v_int[1].any()
    # landed: the integrator PX4 holds against drag is gone, as PX4 resets it on the ground
    fleet.p[0, 2] = 0.0
    fleet.set_velocity(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]]))
    fleet.step(0.005)
    assert not fleet.v_int[0].any() and not fleet.v[0].any()


def recording(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(commands t,e,n,u; samples t,ve,vn,vu) of a step recording, the steps only."""
    d = json.loads((DATA / name).read_text())
    c = np.array(d["commands"])
    s = np.array(d["samples"])
    c = c[c[:, 0] >= d["t_steps_start_s"] - 1e-6]
    s = s[(s[:, 0] >= d["t_steps_start_s"]) & (s[:, 0] <= c[-1, 0] + d["hold_s"])]
    cmd = np.column_stack([c[:, 0], c[:, 2], c[:, 1], -c[:, 3]])
    vel = np.column_stack([s[:, 0], s[:, 5], s[:, 4], -s[:, 6]])
    return cmd, vel


def rms(model: VehicleModel, cmd: np.ndarray, vel: np.ndarray, axis: int) -> float:
    got = replay_setpoints(cmd, vel[:, 0], vel[0, 1:], model)
    return float(np.sqrt(np.mean((got[:, axis] - vel[:, 1 + axis]) ** 2)))


def test_px4_profile_reproduces_the_px4_sitl_recording() -> None:
    cmd, vel = recording("px4-sih-steps.json")
    assert len(vel) > 1500 and np.abs(cmd[:, 2]).max() == pytest.approx(3.0)
    north_px4 = rms(PX4_SIH, cmd, vel, 1)
    north_default = rms(VehicleModel(), cmd, vel, 1)
    # measured: 0.05 m/s against the point mass's 0.31 (2.35 m/s setpoint: 1.8 m/s after 3 s)
    assert north_px4 < 0.08, north_px4
    assert north_default > 3 * north_px4, (north_default, north_px4)
    assert rms(PX4_SIH, cmd, vel, 2) < 0.08  # vertical


def test_px4_profile_speed_after_3_s_as_measured() -> None:
    """The figure issue 9 quotes: 2.35 m/s commanded, 1.8 m/s after 3 s, from hover."""
    fleet = Fleet(np.array([[0.0, 0.0, 50.0]]), model=PX4_SIH)
    fleet.motors_on[:] = True
    fly(fleet, [[0.0, 2.35, 0.0]], 3.0)
    assert fleet.v[0, 1] == pytest.approx(1.8, abs=0.1)
    default = Fleet(np.array([[0.0, 0.0, 50.0]]))
    default.motors_on[:] = True
    fly(default, [[0.0, 2.35, 0.0]], 3.0)
    assert default.v[0, 1] == pytest.approx(2.35, abs=0.01)
    assert math.isfinite(fleet.v_int[0, 1]) and fleet.v_int[0, 1] > 0
