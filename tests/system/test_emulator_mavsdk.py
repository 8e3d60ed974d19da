"""MAVSDK 4.x (the real client, asyncio API) flies three emulated PX4 vehicles over UDP."""

from __future__ import annotations

import asyncio
import itertools
import math

import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from sim_vehicle_stub import Emulator, SimClock, grid_setups
from tests.support.emulator_client import eventually
from tests.support.netutil import free_port_block

SPEEDUP = 2.0
N = 3


async def _fly_north(emu: Emulator, clock: SimClock, system: System) -> float:
    """Arm, take off, offboard north 1 m/s for 2 s, land. Returns metres moved north."""
    sysid = await system.get_system_id()
    action, offboard, tel = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
    assert await eventually(lambda: _health_ok(tel), 10.0)
    await action.arm()
    assert await eventually(tel.armed, 5.0)
    await action.takeoff()
    assert await eventually(lambda: _higher_than(tel, 2.0), 20.0)
    await asyncio.sleep(clock.wall_of(1.0))  # settle in hold
    await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await offboard.start()
    assert emu.state(sysid).mode == "OFFBOARD"
    north0 = emu.state(sysid).position_from_home_ned[0]
    await offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
    await clock.sleep(2.0)
    await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await clock.sleep(1.0)
    moved = emu.state(sysid).position_from_home_ned[0] - north0
    await action.land()
    assert await eventually(lambda: _not(tel.armed), 30.0)  # PX4 disarms after touchdown
    return moved


async def _health_ok(tel: TelemetryAsync) -> bool:
    h = await tel.health()
    return bool(h.is_global_position_ok and h.is_home_position_ok)


async def _higher_than(tel: TelemetryAsync, metres: float) -> bool:
    return (await tel.position()).relative_altitude_m > metres


async def _not(getter) -> bool:
    return not await getter()


async def _scenario() -> None:
    base = free_port_block(N, "udp")
    clock = SimClock(SPEEDUP)
    emu = Emulator(grid_setups(N, spacing_m=8.0), flavour="px4", base_port=base, clock=clock,
                   boot_time_s=1.0)  # fmt: skip
    async with emu:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            for i in range(N):
                await mavsdk.add_any_connection(f"udpin://127.0.0.1:{base + i}")

            async def all_seen() -> bool:
                return await mavsdk.system_count() == N

            assert await eventually(all_seen, 10.0)
            systems = await mavsdk.get_systems()
            ids = sorted([await s.get_system_id() for s in systems])
            assert ids == [1, 2, 3]
            telemetry = {await s.get_system_id(): TelemetryAsync(s) for s in systems}
            for s in systems:
                sysid = await s.get_system_id()
                assert await s.has_autopilot()
                assert await eventually(lambda s=s: _is_px4(s), 5.0), (
                    f"sysid {sysid} not seen as PX4"
                )
                tel = telemetry[sysid]

                async def has_position_and_battery(tel=tel) -> bool:
                    lat = (await tel.position()).latitude_deg
                    pct = (await tel.battery()).remaining_percent
                    return not (math.isnan(lat) or math.isnan(pct))

                assert await eventually(has_position_and_battery, 5.0)
                pos = await tel.position()
                truth = emu.state(sysid)
                assert pos.latitude_deg == pytest.approx(truth.lat_deg, abs=1e-6)
                assert pos.longitude_deg == pytest.approx(truth.lon_deg, abs=1e-6)
                assert (await tel.battery()).remaining_percent == pytest.approx(100.0, abs=1.0)
                assert await tel.armed() is False

            moved = await asyncio.gather(*(_fly_north(emu, clock, s) for s in systems))
            for metres in moved:
                assert metres == pytest.approx(2.0, abs=0.3)
            for sysid in ids:
                st = emu.state(sysid)
                assert st.landed and not st.armed


async def _is_px4(system: System) -> bool:
    return await system.autopilot_type() == Autopilot.PX4


@pytest.mark.timeout(120)
def test_mavsdk_connects_to_three_px4_and_flies_offboard_north() -> None:
    asyncio.run(_scenario())


async def _shared_link_scenario(coalesce: bool) -> None:
    port = free_port_block(1, "udp")
    emu = Emulator(grid_setups(3, sysid_base=21), transport="shared-udp", base_port=port,
                   boot_time_s=0.0, coalesce=coalesce)  # fmt: skip
    async with emu:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")

            async def all_seen() -> bool:
                return await mavsdk.system_count() == 3

            assert await eventually(all_seen, 10.0)
            systems = await mavsdk.get_systems()
            assert sorted([await s.get_system_id() for s in systems]) == [21, 22, 23]
            by_id = {await s.get_system_id(): s for s in systems}
            await ActionAsync(by_id[22]).arm()  # addressed through the shared link
            assert emu.state(22).armed
            assert not emu.state(21).armed and not emu.state(23).armed


@pytest.mark.timeout(60)
@pytest.mark.parametrize("coalesce", [False, True])
def test_mavsdk_one_connection_sees_every_vehicle_of_a_shared_link(coalesce: bool) -> None:
    """Also when the link batches the three vehicles' packets into shared datagrams."""
    asyncio.run(_shared_link_scenario(coalesce))


async def _armable_scenario() -> None:
    boot_s = 4.0
    port = free_port_block(1, "udp")
    clock = SimClock(2.0)
    emu = Emulator(grid_setups(1), flavour="px4", base_port=port, clock=clock, boot_time_s=boot_s)
    async with emu:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")

            async def seen() -> bool:
                return await mavsdk.system_count() == 1

            assert await eventually(seen, 10.0)
            system = (await mavsdk.get_systems())[0]
            tel, action = TelemetryAsync(system), ActionAsync(system)
            # (simulated time, is_armable) once SYS_STATUS has been read (gyro flag comes from it)
            samples: list[tuple[float, bool]] = []
            while clock.now() < boot_s + 3.0:
                h = await tel.health()
                if h.is_gyrometer_calibration_ok:
                    samples.append((clock.now(), bool(h.is_armable)))
                await asyncio.sleep(0.05)
            flips = [t2 for (_, a), (t2, b) in itertools.pairwise(samples) if a != b]
            assert samples and samples[0][1] is False  # booting: pre-arm checks not passed
            assert samples[-1][1] is True  # booted: MAVSDK says the vehicle can arm
            assert len(flips) == 1 and flips[0] < boot_s + 1.0
            assert all(not armable for t, armable in samples if t < boot_s - 0.2)
            h = await tel.health()
            assert h.is_global_position_ok and h.is_home_position_ok
            await action.arm()  # what is_armable promised
            assert await eventually(tel.armed, 5.0)


@pytest.mark.timeout(60)
def test_mavsdk_is_armable_goes_false_to_true_as_px4_boots() -> None:
    asyncio.run(_armable_scenario())
