"""The link layer against the real emulator on loopback: discovery on one link per vehicle and
on one shared link, shared-frame positions vs the emulator's truth, commands, telemetry
requests, and the per-flavour start sequences flying for real."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.dialects.v20.ardupilotmega import MAV_CMD_COMPONENT_ARM_DISARM as ARM

from gcs.frames import Origin
from gcs.link.protocol.command import CommandStatus
from gcs.link.protocol.modes import Flavour
from gcs.link.session.mission_transfer import upload_and_verify
from gcs.link.session.mission_upload import items_for_vehicle
from gcs.link.session.station import GroundStation
from gcs.link.session.station_errors import NoVehicleError, SequenceError
from gcs.scenario.mission_files import load_mission
from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.faults import FaultConfig
from sim_vehicle_stub.vehicles import VehicleSetup
from swarm_base.clock import SimClock
from tests.support.netutil import LOOPBACK, free_port_block, free_udp_port, udp_socket_on_loopback

ROOT = Path(__file__).resolve().parents[2]
ORIGIN = Origin(47.397742, 8.545594, 488.0)
ORIGIN_TUPLE = (ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
SPEEDUP = 10.0


def setups(n: int, spacing_m: float = 7.0) -> list[VehicleSetup]:
    """Vehicles on a line east of the origin, each booting at its own home (own local frame)."""
    out = []
    for k in range(n):
        lat, lon, alt = ORIGIN.to_geodetic(np.array([k * spacing_m, 2.0 * k, 0.0]))
        out.append(VehicleSetup(k + 1, float(lat), float(lon), float(alt), 90.0 - 5 * k))
    return out


def truth_enu(emu: Emulator, sysid: int) -> np.ndarray:
    """The emulator's true position, expressed in our shared frame."""
    st = emu.state(sysid)
    return ORIGIN.to_enu(st.lat_deg, st.lon_deg, st.alt_m)


async def _positions_settle(station: GroundStation, emu: Emulator, tol: float) -> np.ndarray:
    """Shared-frame positions once they track the emulator's truth (or the last try)."""
    err = np.inf
    for _ in range(100):
        snap = station.snapshot()
        truth = np.array([truth_enu(emu, int(s)) for s in snap.sysid])
        err = float(np.nanmax(np.linalg.norm(snap.p - truth, axis=1)))
        if err < tol:
            return err
        await asyncio.sleep(0.02)
    return err


def test_one_link_per_vehicle_discovery_and_shared_frame_positions() -> None:
    async def run() -> None:
        clock = SimClock(SPEEDUP)
        n = 3
        base = free_port_block(n, "udp")
        # exact telemetry: the shared frame against the truth, and each local frame at its
        # home (the PX4 estimate's EKF origin and altitude bias: test_emulator_frames)
        emu = Emulator(
            setups(n), "px4", "udp", base_port=base, clock=clock, ref=ORIGIN_TUPLE,
            boot_time_s=1, estimate_noise=False,
        )  # fmt: skip
        async with emu, GroundStation(ORIGIN, clock=clock) as station:
            for i in range(n):
                await station.add_link(f"udpin:{LOOPBACK}:{base + i}")
            found = await station.wait_for_vehicles(n, timeout_s=20, with_position=True)
            assert sorted((v.link_id, v.sysid) for v in found) == [(0, 1), (1, 2), (2, 3)]
            assert all(v.flavour is Flavour.PX4 for v in found)
            assert await _positions_settle(station, emu, 0.05) < 0.05
            # every vehicle's LOCAL_POSITION_NED is ~0 (its own home), the shared frame is not
            await asyncio.sleep(0.3)
            local = np.array([v.local_ned for v in station.vehicles])
            shared = station.snapshot().p
            assert np.abs(local).max() < 0.05
            spread = np.linalg.norm(shared[:, None] - shared[None], axis=-1).max()
            assert spread > 10.0
            assert all(v.link_quality > 0.95 for v in station.vehicles)

    asyncio.run(run())


def test_shared_link_carries_every_sysid_and_commands_reach_the_right_one() -> None:
    async def run() -> None:
        clock = SimClock(SPEEDUP)
        port = free_udp_port()
        n = 5
        emu = Emulator(
            setups(n),
            "px4",
            "shared-udp",
            base_port=port,
            clock=clock,
            ref=ORIGIN_TUPLE,
            boot_time_s=0.5,
            estimate_noise=False,  # positions against the truth
        )
        async with emu, GroundStation(ORIGIN, clock=clock) as station:
            link = await station.add_link(f"udpin:{LOOPBACK}:{port}")
            found = await station.wait_for_vehicles(n, timeout_s=20, with_position=True)
            assert sorted(v.sysid for v in found) == list(range(1, n + 1))
            assert {v.link_id for v in found} == {0} and len(set(link.peers.values())) == 1
            oks = await asyncio.gather(*(station.request_telemetry(v, 20.0) for v in found))
            assert all(oks)
            assert await _positions_settle(station, emu, 0.05) < 0.05
            # one vehicle told to arm: only that one arms, and the GCS sees it in its heartbeat
            target = station.registry.by_key[(0, 3)]
            await station.command(target, ARM, 1)
            assert [emu.state(s).armed for s in range(1, n + 1)] == [
                False,
                False,
                True,
                False,
                False,
            ]
            await asyncio.sleep(0.3)
            assert [station.registry.armed(v) for v in found] == [v.sysid == 3 for v in found]

    asyncio.run(run())


def test_ardupilot_streams_only_after_interval_requests_then_guided_takeoff() -> None:
    async def run() -> None:
        clock = SimClock(SPEEDUP)
        base = free_port_block(21, "tcp")
        emu = Emulator(
            setups(2),
            "ardupilot",
            "tcp",
            base_port=base,
            clock=clock,
            ref=ORIGIN_TUPLE,
            boot_time_s=12.0,  # arming refused until then, as on a real ArduCopter
        )
        async with emu, GroundStation(ORIGIN, clock=clock) as station:
            for i in range(2):
                await station.add_link(f"tcp:{LOOPBACK}:{base + 10 * i}")
            found = await station.wait_for_vehicles(2, timeout_s=20)
            assert all(v.flavour is Flavour.ARDUPILOT for v in found)
            await asyncio.sleep(0.2)
            assert not any(station.registry.has_position(v) for v in found)  # only HEARTBEAT
            for v in found:
                assert await station.request_telemetry(v, 20.0)
            await station.wait_for_vehicles(2, timeout_s=10, with_position=True)
            assert await _positions_settle(station, emu, 0.05) < 0.05
            v1 = station.registry.by_key[(0, 1)]
            log = await station.start_flying(v1, altitude_m=3.0, arm_wait_s=30.0)
            assert any("retrying" in line for line in log)  # refused during boot, retried
            st = emu.state(1)
            assert st.armed and st.mode == "GUIDED" and st.position_enu[2] > 2.4
            # the vehicle that was not commanded is still on the ground, disarmed
            assert not emu.state(2).armed

    asyncio.run(run())


def test_px4_offboard_needs_the_setpoint_stream_then_flies_on_velocity() -> None:
    async def run() -> None:
        clock = SimClock(SPEEDUP)
        base = free_port_block(1, "udp")
        emu = Emulator(
            setups(1), "px4", "udp", base_port=base, clock=clock, ref=ORIGIN_TUPLE, boot_time_s=1
        )
        async with emu, GroundStation(ORIGIN, clock=clock) as station:
            await station.add_link(f"udpin:{LOOPBACK}:{base}")
            (v,) = await station.wait_for_vehicles(1, timeout_s=20, with_position=True)
            with pytest.raises(SequenceError, match="setpoint stream"):
                from gcs.link.protocol.sequences import px4_offboard_start

                await station.run_sequence(v, px4_offboard_start(timeout_s=1.0))
            climb = np.array([[0.0, 0.0, -1.0]])  # NED: up at 1 m/s

            async def stream() -> None:
                while True:
                    station.send_velocity_ned([v], climb)
                    await asyncio.sleep(0.05 / SPEEDUP)

            task = asyncio.create_task(stream())
            try:
                await station.start_flying(v, altitude_m=2.0)
                t0 = clock.now()
                while clock.now() - t0 < 3.0:
                    await asyncio.sleep(0.02)
                st = emu.state(1)
                assert st.armed and st.mode.upper().startswith("OFFBOARD")
                assert st.position_enu[2] > 1.5
                # the station holds the height the vehicle last reported; compared with the
                # truth at that moment of the vehicle's own clock (it climbs at ~1 m/s, so a
                # wall-clock hiccup of 20 ms at this speedup is 0.2 m by now: CI of 19e87b2
                # failed on 0.345 m against the truth now; 10 runs read 0.185-0.345, the 0.155 m
                # relative-altitude bias of PX4 included)
                snap = station.snapshot()
                age = clock.now() - emu.autopilot(1).boot_s - snap.position_boot_s[0]
                then = truth_enu(emu, 1)[2] - st.velocity_enu[2] * max(0.0, age)
                assert abs(snap.p[0, 2] - then) < 0.3
            finally:
                task.cancel()

    asyncio.run(run())


def test_signing_with_the_emulator_right_key_works_unsigned_and_wrong_key_do_not() -> None:
    key = bytes(range(100, 132))

    async def run() -> None:
        clock = SimClock(SPEEDUP)
        base = free_port_block(1, "udp")
        emu = Emulator(
            setups(1),
            "px4",
            "udp",
            base_port=base,
            clock=clock,
            ref=ORIGIN_TUPLE,
            signing_key=key,
            boot_time_s=0.5,
        )
        url = f"udpin:{LOOPBACK}:{base}"
        async with emu:
            # wrong key: every vehicle packet fails the signature check, nobody is discovered
            async with GroundStation(ORIGIN, clock=clock, signing_key=bytes(32)) as station:
                link = await station.add_link(url)
                with pytest.raises(NoVehicleError):
                    await station.wait_for_vehicles(1, timeout_s=1.0)
                assert link.stats.bad_signature > 0 and link.stats.rx_packets == 0
            # no key: telemetry is readable, but the vehicle ignores our unsigned command
            async with GroundStation(ORIGIN, clock=clock) as station:
                await station.add_link(url)
                (v,) = await station.wait_for_vehicles(1, timeout_s=10)
                out = await station.command(v, ARM, 1, timeout_s=0.5, retries=1, check=False)
                assert out.status is CommandStatus.TIMED_OUT
                assert not emu.state(1).armed
            # the right key: the same command is accepted
            async with GroundStation(ORIGIN, clock=clock, signing_key=key) as station:
                link = await station.add_link(url)
                (v,) = await station.wait_for_vehicles(1, timeout_s=10)
                out = await station.command(v, ARM, 1)
                assert out.ok and link.stats.bad_signature == 0
                assert emu.state(1).armed

    asyncio.run(run())


def test_two_links_with_the_same_sysids_are_separate_vehicles_and_silence_marks_lost() -> None:
    async def run() -> None:
        clock = SimClock(SPEEDUP)
        ports = [free_udp_port(), free_udp_port()]
        emus = [
            Emulator(
                setups(3),
                "px4",
                "shared-udp",
                base_port=port,
                clock=clock,
                ref=ORIGIN_TUPLE,
                boot_time_s=0.5,
            )
            for port in ports
        ]
        async with emus[0], emus[1], GroundStation(ORIGIN, clock=clock) as station:
            for port in ports:
                await station.add_link(f"udpin:{LOOPBACK}:{port}")
            found = await station.wait_for_vehicles(6, timeout_s=20)
            assert sorted(v.key for v in found) == [(0, 1), (0, 2), (0, 3), (1, 1), (1, 2), (1, 3)]
            # sysid 2 behind the second link is a different vehicle from sysid 2 behind the first
            await station.command(station.registry.by_key[(1, 2)], ARM, 1)
            assert emus[1].state(2).armed and not emus[0].state(2).armed
            # a vehicle that goes silent is marked lost after the heartbeat timeout
            emus[0].set_silent(3)
            t0 = clock.now()
            while clock.now() - t0 < station.registry.heartbeat_timeout_s + 1.0:
                await asyncio.sleep(0.02)
            snap = station.snapshot()
            lost = {key for key, is_lost in zip(snap.keys, snap.lost, strict=True) if is_lost}
            assert lost == {(0, 3)}

    asyncio.run(run())


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_mission_upload_and_read_back_survive_loss_and_duplicates(flavour: str) -> None:
    plan = load_mission(ROOT / "missions" / "examples" / "survey-square.plan")

    async def run() -> None:
        clock = SimClock(SPEEDUP)
        transport = "udp" if flavour == "px4" else "tcp"
        base = free_port_block(1, transport)
        faults = FaultConfig(loss_in_pct=10.0, loss_out_pct=10.0, duplicate_pct=10.0, seed=4)
        emu = Emulator(
            setups(1),
            flavour,
            transport,
            base_port=base,
            clock=clock,
            ref=ORIGIN_TUPLE,
            faults=faults,
        )
        url = f"udpin:{LOOPBACK}:{base}" if flavour == "px4" else f"tcp:{LOOPBACK}:{base}"
        async with emu, GroundStation(ORIGIN, clock=clock) as station:
            await station.add_link(url)
            (v,) = await station.wait_for_vehicles(1, timeout_s=20)
            items = items_for_vehicle(plan, v.flavour)
            skip = 1 if flavour == "ardupilot" else 0  # ArduPilot's home slot
            # A short mission is only a few dozen packets, so 10 % loss may spare one round:
            # repeat the round trip (each must read back equal) until loss has hit both ways.
            for _ in range(8):
                report = await upload_and_verify(station, v, items)
                assert report.equal, report.differences
                stored = emu.autopilot(1).mission.server.items(0)
                assert [(it.command, it.x, it.y) for it in stored[skip:]] == [
                    (it.command, it.x, it.y) for it in items[skip:]
                ]
                faults_hit = emu.counters()
                if faults_hit["rx_dropped_fault"] > 0 and faults_hit["tx_dropped_fault"] > 0:
                    break
            assert faults_hit["rx_dropped_fault"] > 0 and faults_hit["tx_dropped_fault"] > 0

    asyncio.run(run())


def test_the_emulator_reads_a_burst_of_setpoints_in_a_few_wakeups_and_takes_every_one() -> None:
    """300 setpoint datagrams sent while the emulator's loop is busy are all received, read
    in batches (up to 256 per readiness event), not one per loop iteration."""

    async def run() -> tuple[int, int]:
        port = free_udp_port()
        emu = Emulator(setups(3), "px4", "shared-udp", base_port=port, boot_time_s=0.0)
        async with emu:
            await asyncio.sleep(0.2)
            tx = udp_socket_on_loopback(timeout_s=2.0)
            mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
            setpoint = mavlink.MAVLink_set_position_target_local_ned_message(
                0,
                1,
                1,
                mavlink.MAV_FRAME_LOCAL_NED,
                0b110111000111,
                0,
                0,
                0,
                1,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
            before = emu.stats.setpoints_received, emu.counters()["rx_wakeups"]
            try:
                for _ in range(300):  # no await: the emulator's loop cannot run meanwhile
                    tx.sendto(setpoint.pack(mav), emu.addresses()[1])
                for _ in range(100):
                    await asyncio.sleep(0.02)
                    if emu.stats.setpoints_received - before[0] >= 300:
                        break
            finally:
                tx.close()
            return (
                emu.stats.setpoints_received - before[0],
                emu.counters()["rx_wakeups"] - before[1],
            )

    received, wakeups = asyncio.run(run())
    assert received == 300
    assert 1 <= wakeups <= 10
