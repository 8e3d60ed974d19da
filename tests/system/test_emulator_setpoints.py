"""The emulator's setpoint fast path (wire fields, no message object) does to its vehicles what
the message path does: the same velocity and heading targets, the same counters, and whatever
it must not take (position setpoints, broadcasts, another component, other vehicles, a silent
vehicle, a bad CRC, a new source address) still reaches the message path."""

from __future__ import annotations

import math
import socket
from typing import Any

import numpy as np
import pytest

from sim_vehicle_stub import SimClock, VehicleSetup
from sim_vehicle_stub.faults import FaultConfig
from tests.support.emulator_client import (
    HOME,
    VELOCITY_ONLY,
    command,
    mavlink,
    px4_on_udp,
    send_velocity_ned,
    wait_until,
)

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
IGNORE_YAW = 1024
PREP = 5  # setpoints before OFFBOARD is asked for
POSITION_ONLY = 0b110111111000  # x, y, z only
ANOTHER = (0, 3, 4)  # (vn, ve, vd) sent to the wrong component or a vehicle not on the link


def _setpoints(mav: mavlink.MAVLink) -> list[bytes]:
    """One of each case, each packed as ``gcs fly`` or another ground station would send it."""

    def sp(target: int, comp: int, frame: int, mask: int, xyz: Any, v: Any, yaw: float) -> bytes:
        msg = mavlink.MAVLink_set_position_target_local_ned_message(
            0, target, comp, frame, mask, *xyz, *v, 0, 0, 0, yaw, 0
        )
        return bytes(msg.pack(mav))

    ned, offset = mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED
    bad_crc = bytearray(sp(1, 1, ned, VELOCITY_ONLY, (0, 0, 0), (9, 9, 9), 0))
    bad_crc[-1] ^= 0x5A
    return [
        sp(1, 1, ned, VELOCITY_ONLY, (0, 0, 0), (1.5, -2.0, -0.5), 0.0),
        sp(0, 0, ned, VELOCITY_ONLY, (0, 0, 0), (-1.0, 0.0, 0.0), 0.0),  # broadcast: all three
        sp(2, 0, offset, VELOCITY_ONLY & ~IGNORE_YAW, (0, 0, 0), (0.25, 0.5, 0.75), 1.25),
        sp(2, 1, ned, VELOCITY_ONLY & ~IGNORE_YAW, (0, 0, 0), (0.5, -0.25, 0.0), math.nan),
        sp(3, 1, ned, POSITION_ONLY, (4.0, 5.0, -6.0), (0, 0, 0), 0.0),  # message path
        sp(2, 5, ned, VELOCITY_ONLY, (0, 0, 0), ANOTHER, 0.0),  # another component: ignored
        sp(9, 1, ned, VELOCITY_ONLY, (0, 0, 0), ANOTHER, 0.0),  # not on this link: ignored
        sp(4, 1, ned, VELOCITY_ONLY, (0, 0, 0), ANOTHER, 0.0),  # a silent vehicle: ignored
        sp(1, 1, offset, VELOCITY_ONLY, (0, 0, 0), (0.0, 1.0, 0.0), 0.0),
        bytes(bad_crc),  # counted malformed, nothing applied
    ]


def _from_elsewhere(mav: mavlink.MAVLink) -> bytes:
    """A setpoint for vehicle 3 from a socket the emulator does not send to."""
    msg = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 3, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, 0, 0, 0, 0.0, 2.0, 0.0, 0, 0, 0, 0, 0
    )
    return bytes(msg.pack(mav))


def _fly(fast: bool) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    vehicles = [VehicleSetup(i, HOME[0] + 1e-4 * i, HOME[1], HOME[2]) for i in (1, 2, 3, 4)]
    faults = FaultConfig(silent_sysids={4})
    with px4_on_udp(vehicles, SimClock(1.0), faults, transport="shared-udp") as (emu, conn):
        if not fast:
            for link in emu.links:
                link.setpoint_fields = None
        for sysid in (1, 2, 3):  # armed and in OFFBOARD, where PX4 flies setpoints
            assert command(conn, sysid, ARM, 1)[0] == 0
            for _ in range(PREP):
                send_velocity_ned(conn, sysid, 0.0, 0.0, -0.5)
            assert command(conn, sysid, mavlink.MAV_CMD_DO_SET_MODE, 1, 6)[0] == 0
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        # one datagram, as a coalescing ground station sends a tick's setpoints
        (emulator,) = conn.clients
        conn.port.sendto(b"".join(_setpoints(mav)), emulator)
        # and the same from another socket: not where the emulator sends, so the message
        # path (which checks the source and re-points) must take all of it
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            other.sendto(_from_elsewhere(mav), emulator)
        finally:
            other.close()
        # the other socket's datagram, read after ours, re-points where the emulator sends
        assert wait_until(lambda: emu.links[0].counters.remote_moves >= 1, 5.0)
        link = emu.links[0].counters
        seen = {
            "setpoints_received": emu.stats.setpoints_received,
            "rx_messages": link.rx_messages,
            "rx_malformed": link.rx_malformed,
            "remote_moves": link.remote_moves,
            "handler_errors": emu.handler_errors,
        }
        per_vehicle = []
        for sysid in (1, 2, 3, 4):
            ap = emu.autopilot(sysid)
            i = ap.index
            per_vehicle.append(
                {
                    "rx": ap.rx_types.get("SET_POSITION_TARGET_LOCAL_NED", 0),
                    "setpoints": ap.counters["setpoints"],
                    "v_target": emu.world.v_target[i].tolist(),
                    "hold": emu.world.hold_axis[i].tolist(),
                    "heading": float(emu.world.heading[i]),
                    "phase": str(ap.phase),
                }
            )
        return seen, per_vehicle


@pytest.mark.timeout(60)
def test_fast_setpoints_do_what_the_message_path_does() -> None:
    fast_link, fast_vehicles = _fly(fast=True)
    slow_link, slow_vehicles = _fly(fast=False)
    assert fast_link == slow_link
    assert fast_vehicles == slow_vehicles
    # and what that is, so both paths cannot be equally wrong: besides the PREP before
    # OFFBOARD, 1 took its two and the broadcast; 2 its two and the broadcast; 3 the
    # broadcast, its position setpoint and the one from another socket; 4 (silent) nothing
    assert [v["rx"] for v in fast_vehicles] == [PREP + 3, PREP + 3, PREP + 3, 0]
    assert fast_link["setpoints_received"] == 3 * PREP + 9
    assert fast_link["rx_malformed"] == 1 and fast_link["remote_moves"] == 1
    # the last word (east, north, up): 1 LOCAL_OFFSET_NED 1 m/s east; 2 NED (0.5, -0.25, 0)
    # with the yaw of the one before (a NaN yaw is not taken); 3 from the other socket
    assert np.allclose(fast_vehicles[0]["v_target"], (1.0, 0.0, 0.0))
    assert np.allclose(fast_vehicles[1]["v_target"], (-0.25, 0.5, 0.0))
    assert fast_vehicles[1]["heading"] == pytest.approx(1.25)
    assert np.allclose(fast_vehicles[2]["v_target"], (2.0, 0.0, 0.0))
