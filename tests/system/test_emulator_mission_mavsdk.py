"""MAVSDK 4.x (real client, asyncio API) against the emulated PX4 (UDP) and ArduPilot (TCP).

Uploads a 4-item mission with ``mission_raw``, downloads it back, arms and flies it in AUTO,
and checks what MAVSDK reports (progress, mission finished) against where the vehicle is.
"""

from __future__ import annotations

import asyncio
import math

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.plugins.mission_raw import MissionItem
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.geo import geodetic_to_enu
from sim_vehicle_stub.vehicles import VehicleSetup
from swarm_base.clock import SimClock
from tests.support.emulator_client import eventually
from tests.support.netutil import free_tcp_port, free_udp_port

HOME = (47.397742, 8.545594, 488.0)
SPEEDUP = 4.0
M_PER_DEG_LAT = 111_195.0


def _offset(north_m: float, east_m: float) -> tuple[int, int]:
    lat = HOME[0] + north_m / M_PER_DEG_LAT
    lon = HOME[1] + east_m / (M_PER_DEG_LAT * math.cos(math.radians(HOME[0])))
    return round(lat * 1e7), round(lon * 1e7)


def _item(seq: int, command: int, north: float, east: float, alt: float) -> MissionItem:
    x, y = _offset(north, east)
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    return MissionItem(seq, rel, command, int(seq == 0), 1, 0.0, 0.0, 0.0, math.nan, x, y, alt, 0)


MISSION = [
    _item(0, mav.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 5.0),
    _item(1, mav.MAV_CMD_NAV_WAYPOINT, 15.0, 0.0, 5.0),
    _item(2, mav.MAV_CMD_NAV_WAYPOINT, 15.0, 12.0, 7.0),
    _item(3, mav.MAV_CMD_NAV_WAYPOINT, 0.0, 12.0, 6.0),
]


def _fields(it: MissionItem) -> tuple:
    """Every field of a raw item; NaN made comparable."""
    vals = (it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2,
            it.param3, it.param4, it.x, it.y, it.z, it.mission_type)  # fmt: skip
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in vals)


def _enu_of(state) -> tuple[float, float, float]:
    """Where GLOBAL_POSITION_INT puts the vehicle, as ENU metres from HOME."""
    e = geodetic_to_enu(*HOME, state.lat_deg, state.lon_deg, state.alt_m)
    return float(e[0]), float(e[1]), float(e[2])


def _enu_of_item(item: MissionItem) -> tuple[float, float, float]:
    e = geodetic_to_enu(*HOME, item.x * 1e-7, item.y * 1e-7, HOME[2] + item.z)
    return float(e[0]), float(e[1]), float(e[2])


async def _arm_when_ready(action: ActionAsync, attempts: int = 40) -> None:
    """PX4 refuses to arm until its estimator is ready; a GCS retries."""
    for _ in range(attempts):
        try:
            await action.arm()
            return
        except Exception:  # ActionError: denied / temporarily rejected while booting
            await asyncio.sleep(0.25)
    raise AssertionError("vehicle never accepted ARM")


async def _scenario() -> dict:
    port = free_udp_port()
    emulator = Emulator(
        [VehicleSetup(1, *HOME)],
        flavour="px4",
        base_port=port,
        clock=SimClock(SPEEDUP),
        boot_time_s=2.0,
    )
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    result: dict = {}
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        async with emulator:
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None, "MAVSDK never saw the emulated autopilot"
            mission = MissionRawAsync(system)
            action = ActionAsync(system)
            await mission.upload_mission(MISSION)
            result["downloaded"] = await mission.download_mission()

            progress: list[tuple[int, int]] = []

            async def watch() -> None:
                async for p in mission.subscribe_mission_progress():
                    progress.append((p.current, p.total))

            watcher = asyncio.create_task(watch())
            await _arm_when_ready(action)
            await mission.start_mission()
            result["finished"] = await eventually(mission.is_mission_finished, timeout_s=30.0)

            async def settled() -> bool:  # it holds at the last item once there
                st = emulator.state(1)
                return math.dist(_enu_of(st)[:2], _enu_of_item(MISSION[3])[:2]) < 0.5 and (
                    math.hypot(*st.velocity_enu) < 0.2
                )

            result["settled"] = await eventually(settled, timeout_s=15.0)
            result["state"] = emulator.state(1)
            watcher.cancel()
            result["progress"] = progress
            result["server"] = emulator.autopilot(1).mission.server
    return result


@pytest.mark.timeout(90)
def test_mavsdk_uploads_downloads_and_flies_a_mission_raw_on_px4() -> None:
    r = asyncio.run(_scenario())
    assert [_fields(i) for i in r["downloaded"]] == [_fields(i) for i in MISSION]
    assert r["finished"], f"mission not finished; progress seen: {r['progress']}"
    currents = [c for c, total in r["progress"] if total == 4]
    # MAVSDK derives progress from MISSION_ITEM_REACHED (current = reached + 1)
    for expected in (1, 2, 3, 4):
        assert expected in currents, r["progress"]
    assert currents == sorted(currents)
    state = r["state"]
    enu, want = _enu_of(state), _enu_of_item(MISSION[3])
    assert r["settled"], f"vehicle at {enu}, last item at {want}"
    assert math.dist(enu[:2], want[:2]) < 0.5
    assert abs(enu[2] - want[2]) < 0.3
    assert state.armed and not state.landed
    assert r["server"].mission_complete


async def _set_current_and_clear() -> dict:
    port = free_udp_port()
    emulator = Emulator(
        [VehicleSetup(1, *HOME)], flavour="px4", base_port=port, clock=SimClock(SPEEDUP)
    )
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    out: dict = {}
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        async with emulator:
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            mission = MissionRawAsync(system)
            server = emulator.autopilot(1).mission.server
            await mission.upload_mission(MISSION)
            await mission.set_current_mission_item(2)  # MAVSDK waits for MISSION_CURRENT == 2
            out["current"] = server.current_seq
            out["marked"] = [i.current for i in await mission.download_mission()]
            await mission.clear_mission()
            out["after_clear"] = await mission.download_mission()
            try:
                await mission.start_mission()
                out["start"] = "accepted"
            except Exception as exc:  # MissionRawError(DENIED): nothing to fly
                out["start"] = repr(exc)
    return out


@pytest.mark.timeout(60)
def test_mavsdk_set_current_item_and_clear_mission_on_px4() -> None:
    r = asyncio.run(_set_current_and_clear())
    assert r["current"] == 2
    assert r["marked"] == [0, 0, 1, 0]
    assert r["after_clear"] == []
    assert "DENIED" in r["start"]


AP_HOME = (-35.363262, 149.165237, 584.0)


async def _ardupilot_round_trip() -> dict:
    port = free_tcp_port()
    emulator = Emulator(
        [VehicleSetup(1, *AP_HOME)], flavour="ardupilot", base_port=port, clock=SimClock(SPEEDUP)
    )
    lat, lon = round(AP_HOME[0] * 1e7), round(AP_HOME[1] * 1e7)
    rel, cmd = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav
    items = [
        MissionItem(0, mav.MAV_FRAME_GLOBAL, cmd.MAV_CMD_NAV_WAYPOINT, 1, 1, 0, 0, 0, 0, lat, lon,
                    AP_HOME[2], 0),
        MissionItem(1, rel, cmd.MAV_CMD_NAV_TAKEOFF, 0, 1, 0, 0, 0, 0, 0, 0, 10.0, 0),
        MissionItem(2, rel, cmd.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, lat + 2000, lon, 10.0, 0),
        MissionItem(3, rel, cmd.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1, 0, 0, 0, 0, 0, 0, 0.0, 0),
    ]  # fmt: skip
    out: dict = {"uploaded": items}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with emulator, Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"tcpout://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        mission = MissionRawAsync(system)
        # ArduPilot refuses uploads while it boots (HEARTBEAT MAV_STATE_BOOT), as SITL does
        while emulator.autopilot(1).system_status() == mav.MAV_STATE_BOOT:
            await asyncio.sleep(0.05)
        await mission.upload_mission(items)
        out["downloaded"] = await mission.download_mission()
        await mission.clear_mission()  # MAVSDK clears ArduPilot by uploading one blank item
        out["after_clear"] = await mission.download_mission()
    return out


@pytest.mark.timeout(60)
def test_mavsdk_mission_raw_round_trip_and_clear_on_ardupilot() -> None:
    r = asyncio.run(_ardupilot_round_trip())

    # equal in every field but ``current``: ArduPilot marks only the item it is flying
    def no_current(it: MissionItem) -> tuple:
        f = _fields(it)
        return f[:3] + f[4:]

    # equal, except that RTL has no position in ArduPilot's storage: it reads back in frame 0
    rtl = r["uploaded"][3]
    expected = [*r["uploaded"][:3], MissionItem(
        rtl.seq, mav.MAV_FRAME_GLOBAL, rtl.command, rtl.current, rtl.autocontinue,
        0, 0, 0, 0, 0, 0, 0.0, 0,
    )]  # fmt: skip
    assert [no_current(i) for i in r["downloaded"]] == [no_current(i) for i in expected]
    assert [i.current for i in r["downloaded"]] == [0, 0, 0, 0]
    # after clearing, only item 0 (home, as ArduPilot reports it) is left
    (home,) = r["after_clear"]
    assert (home.frame, home.command) == (mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_NAV_WAYPOINT)
    assert (home.x, home.y) == (round(AP_HOME[0] * 1e7), round(AP_HOME[1] * 1e7))
    assert home.z == pytest.approx(AP_HOME[2])
