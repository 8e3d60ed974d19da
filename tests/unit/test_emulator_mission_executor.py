"""AUTO mission execution against the shared vehicle dynamics, without sockets.

The executor's velocity setpoints drive ``swarm_base.dynamics.Fleet`` exactly as the
emulated autopilot does; the assertions are about where the vehicle goes and what it reports.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle_stub.geo import geodetic_to_enu
from sim_vehicle_stub.mission_executor import MissionExecutor
from sim_vehicle_stub.mission_items import MISSION, MissionItem
from sim_vehicle_stub.mission_server import MissionServer
from swarm_base.dynamics import Fleet

HOME = (47.397742, 8.545594, 488.0)
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
DT = 0.02


def item(
    seq: int, cmd: int, north: float = 0.0, east: float = 0.0, alt: float = 0.0, **kw
) -> MissionItem:
    """An item at ``north``/``east`` metres from home (lat/lon 0 when both are 0 for LAND)."""
    lat = HOME[0] + north / 111_195.0
    lon = HOME[1] + east / (111_195.0 * math.cos(math.radians(HOME[0])))
    fields = dict(
        seq=seq, frame=REL, command=cmd, current=0, autocontinue=1,
        param1=0.0, param2=0.0, param3=0.0, param4=float("nan"),
        x=round(lat * 1e7), y=round(lon * 1e7), z=float(alt), mission_type=MISSION,
    )  # fmt: skip
    fields.update(kw)
    return MissionItem(**fields)


def ned_of(it: MissionItem) -> np.ndarray:
    enu = geodetic_to_enu(*HOME, it.x * 1e-7, it.y * 1e-7, HOME[2] + it.z)
    return np.array([enu[1], enu[0], -enu[2]])


class Flight:
    """One vehicle flying a stored mission through the executor and the point-mass model."""

    def __init__(self, flavour: str, items: list[MissionItem], start_ned=(0.0, 0.0, 0.0)) -> None:
        self.server = MissionServer(1, 1, flavour, home=HOME)
        self.server._store[MISSION] = list(items)  # as if uploaded
        self.server.mission_version += 1
        self.executor = MissionExecutor(self.server)
        n, e, d = start_ned
        self.fleet = Fleet(np.array([[e, n, -d]]))
        self.fleet.motors_on[:] = True
        self.t = 0.0
        self.reached: list[tuple[float, int]] = []
        self.messages: list = []
        self.max_speed_xy = 0.0
        self.last = None
        self.trace: list[tuple[float, np.ndarray]] = []

    @property
    def ned(self) -> np.ndarray:
        p = self.fleet.p[0]
        return np.array([p[1], p[0], -p[2]])

    def run(self, seconds: float, stop_when_complete: bool = True):
        if not self.executor.active:
            assert self.executor.start(self.t, self.ned, bool(self.fleet.on_ground[0]))
        end = self.t + seconds
        while self.t < end:
            step = self.executor.update(self.t, self.ned, bool(self.fleet.on_ground[0]))
            self.last = step
            for m in step.messages:
                self.messages.append(m)
                if m.get_type() == "MISSION_ITEM_REACHED":
                    self.reached.append((self.t, m.seq))
            v = step.velocity_ned
            self.fleet.set_velocity(np.array([[v[1], v[0], -v[2]]]))
            self.fleet.step(DT)
            self.t += DT
            self.trace.append((self.t, self.ned))
            self.max_speed_xy = max(self.max_speed_xy, float(np.hypot(*self.fleet.v[0, :2])))
            if step.landed_final:
                self.fleet.motors_on[:] = False  # the autopilot disarms
            if stop_when_complete and step.complete:
                break
        return self.last


def test_px4_takeoff_waypoints_land_reaches_every_item_in_order_and_lands_at_the_point() -> None:
    items = [
        item(0, mav.MAV_CMD_NAV_TAKEOFF, alt=5.0),
        item(1, mav.MAV_CMD_NAV_WAYPOINT, north=20.0, alt=5.0),
        item(2, mav.MAV_CMD_NAV_WAYPOINT, north=20.0, east=15.0, alt=8.0),
        item(3, mav.MAV_CMD_NAV_LAND, north=0.0, east=15.0),
    ]
    flight = Flight("px4", items)
    step = flight.run(120.0)
    assert [seq for _, seq in flight.reached] == [0, 1, 2, 3]
    assert step.complete and step.landed_final
    land = ned_of(items[3])
    assert np.hypot(*(flight.ned[:2] - land[:2])) < 0.6
    assert flight.ned[2] == pytest.approx(0.0, abs=0.05)
    assert flight.server.mission_complete
    current = flight.server.mission_current_message()
    assert current.seq == 3 and current.mission_state == mav.MISSION_STATE_COMPLETE
    # PX4 cruise default 5 m/s is respected
    assert 4.0 < flight.max_speed_xy <= 5.2


def test_waypoint_acceptance_radius_and_hold_time() -> None:
    items = [
        item(0, mav.MAV_CMD_NAV_TAKEOFF, alt=4.0),
        item(1, mav.MAV_CMD_NAV_WAYPOINT, north=30.0, alt=4.0, param1=3.0, param2=5.0),
        item(2, mav.MAV_CMD_NAV_WAYPOINT, north=30.0, east=10.0, alt=4.0),
    ]
    flight = Flight("px4", items)
    flight.run(60.0)
    times = {seq: t for t, seq in flight.reached}
    assert list(times) == [0, 1, 2]
    wp1 = ned_of(items[1])
    entered = next(t for t, p in flight.trace if np.hypot(*(p[:2] - wp1[:2])) <= 5.0)
    # accepted on entering the 5 m radius (param2), reported reached after the 3 s hold
    assert times[1] - entered == pytest.approx(3.0, abs=0.1)
    at_reach = next(p for t, p in flight.trace if t >= times[1])
    assert np.hypot(*(at_reach[:2] - wp1[:2])) < 5.0


def test_ardupilot_skips_home_item_and_holds_at_the_last_waypoint() -> None:
    items = [
        item(0, mav.MAV_CMD_NAV_WAYPOINT, frame=mav.MAV_FRAME_GLOBAL, alt=HOME[2]),  # home
        item(1, mav.MAV_CMD_NAV_TAKEOFF, alt=6.0),
        item(2, mav.MAV_CMD_NAV_WAYPOINT, north=-25.0, east=10.0, alt=6.0),
    ]
    flight = Flight("ardupilot", items)
    step = flight.run(60.0)
    assert [seq for _, seq in flight.reached] == [1, 2]
    assert step.complete and not step.landed_final
    flight.run(5.0, stop_when_complete=False)  # keeps holding at the last item
    target = ned_of(items[2])
    assert np.linalg.norm(flight.ned - target) < 0.3
    assert np.linalg.norm(flight.fleet.v[0]) < 0.2


def test_rtl_item_climbs_returns_home_and_lands() -> None:
    items = [
        item(0, mav.MAV_CMD_NAV_TAKEOFF, alt=5.0),
        item(1, mav.MAV_CMD_NAV_WAYPOINT, north=30.0, alt=5.0),
        item(2, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, x=0, y=0, frame=mav.MAV_FRAME_MISSION),
    ]
    flight = Flight("ardupilot", items)  # RTL_ALT 15 m
    peak = 0.0
    server, executor = flight.server, flight.executor
    executor.start(0.0, flight.ned, True)
    step = None
    while flight.t < 200.0:
        step = executor.update(flight.t, flight.ned, bool(flight.fleet.on_ground[0]))
        v = step.velocity_ned
        flight.fleet.set_velocity(np.array([[v[1], v[0], -v[2]]]))
        flight.fleet.step(DT)
        flight.t += DT
        peak = max(peak, float(flight.fleet.p[0, 2]))
        if step.complete:
            break
    assert step is not None and step.complete and step.landed_final
    assert peak == pytest.approx(15.0, abs=1.0)
    assert np.hypot(*flight.ned[:2]) < 0.6
    assert server.current_seq == 2


def test_change_speed_item_sets_cruise_speed() -> None:
    items = [
        item(0, mav.MAV_CMD_NAV_TAKEOFF, alt=5.0),
        item(
            1,
            mav.MAV_CMD_DO_CHANGE_SPEED,
            x=0,
            y=0,
            frame=mav.MAV_FRAME_MISSION,
            param1=1.0,
            param2=2.0,
        ),
        item(2, mav.MAV_CMD_NAV_WAYPOINT, north=40.0, alt=5.0),
    ]
    flight = Flight("px4", items)
    flight.run(60.0)
    assert [seq for _, seq in flight.reached] == [0, 1, 2]
    assert 1.8 < flight.max_speed_xy <= 2.1


def test_set_current_in_flight_jumps_and_reupload_restarts_from_current() -> None:
    items = [
        item(0, mav.MAV_CMD_NAV_TAKEOFF, alt=5.0),
        item(1, mav.MAV_CMD_NAV_WAYPOINT, north=50.0, alt=5.0),
        item(2, mav.MAV_CMD_NAV_WAYPOINT, east=-10.0, alt=5.0),
    ]
    flight = Flight("px4", items)
    flight.run(5.0, stop_when_complete=False)  # climbing / heading north
    assert flight.server.set_current(2)
    step = flight.run(40.0)
    assert step.complete
    assert 1 not in [seq for _, seq in flight.reached]  # item 1 was skipped
    assert np.hypot(*(flight.ned[:2] - ned_of(items[2])[:2])) < 2.0


def test_executor_refuses_to_start_without_a_mission() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    executor = MissionExecutor(server)
    assert not executor.start(0.0, (0.0, 0.0, 0.0), True)
    step = executor.update(0.0, (0.0, 0.0, 0.0), True)
    assert step.phase == "idle" and not step.velocity_ned.any()


def test_px4_waits_at_an_item_without_autocontinue_until_the_next_is_set() -> None:
    items = [
        item(0, mav.MAV_CMD_NAV_TAKEOFF, alt=4.0),
        item(1, mav.MAV_CMD_NAV_WAYPOINT, north=10.0, alt=4.0, autocontinue=0),
        item(2, mav.MAV_CMD_NAV_WAYPOINT, north=10.0, east=10.0, alt=4.0),
    ]
    flight = Flight("px4", items)
    step = flight.run(30.0, stop_when_complete=False)
    assert [seq for _, seq in flight.reached] == [0, 1]
    assert step.phase == "paused" and not step.complete
    assert np.linalg.norm(flight.ned - ned_of(items[1])) < 0.3  # waiting at item 1
    assert flight.server.set_current(2)
    step = flight.run(30.0)
    assert step.complete and [seq for _, seq in flight.reached] == [0, 1, 2]


def test_absolute_altitude_frame_is_relative_to_home_altitude_amsl() -> None:
    items = [
        item(0, mav.MAV_CMD_NAV_TAKEOFF, alt=3.0),
        item(
            1,
            mav.MAV_CMD_NAV_WAYPOINT,
            north=5.0,
            alt=HOME[2] + 7.0,
            frame=mav.MAV_FRAME_GLOBAL_INT,
        ),
    ]
    flight = Flight("px4", items)
    flight.run(30.0)
    flight.run(5.0, stop_when_complete=False)
    assert -flight.ned[2] == pytest.approx(7.0, abs=0.1)  # 7 m above home, not 495 m
    assert flight.ned[0] == pytest.approx(5.0, abs=0.2)
