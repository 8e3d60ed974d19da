"""What one velocity setpoint costs the emulator to receive (a measurement, not a test).

A ground station flying N vehicles over one shared link sends 20 N setpoints a second, packed
into datagrams (``--coalesce`` / a router): at 1000 vehicles that is the emulator's largest
receive load. Here one emulator of ``--vehicles`` PX4 vehicles on a shared UDP link, in
OFFBOARD, is handed datagrams of velocity SET_POSITION_TARGET_LOCAL_NED (one per vehicle, as
a tick sends them, 1400 bytes a datagram) straight through its link's receive entry point
(``Link.on_bytes``, what the socket callback calls), and the CPU per setpoint is printed for
the wire-field path (``Link.setpoint_fields``, the default) and the message path (pymavlink
message object and dispatch, as for every other message). Best of ``--repeat`` runs.

    python benchmarks/emulator_setpoints.py [--vehicles 250] [--ticks 200] [--repeat 5]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.endpoint import join_datagrams
from sim_vehicle_stub.vehicles import grid_setups
from swarm_base.clock import SimClock

VELOCITY_ONLY = 3527  # ignore position, acceleration, yaw and yaw rate (what gcs fly sends)


def tick_datagrams(n: int, k: int) -> list[bytes]:
    """Tick ``k``'s setpoints for vehicles 1..n from a GCS (sysid 255), packed in datagrams."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    packets = []
    for sysid in range(1, n + 1):
        a = 0.1 * k + sysid
        msg = mavlink.MAVLink_set_position_target_local_ned_message(
            k, sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
            0, 0, 0, math.cos(a), math.sin(a), -0.2, 0, 0, 0, 0, 0,
        )  # fmt: skip
        packets.append(bytes(msg.pack(mav)))
    return join_datagrams(packets)


async def measure(n: int, ticks: int, repeat: int, port: int) -> dict[str, float]:
    emu = Emulator(
        grid_setups(n, spacing_m=4.0),
        transport="shared-udp",
        base_port=port,
        boot_time_s=0.0,
        clock=SimClock(),
    )
    await emu.start()
    try:
        for ap in emu.autopilots:  # in-process, no MAVLink: armed, OFFBOARD on the next setpoint
            ap.cmd_arm(True, True, emu.clock.now(), [])
            ap.offboard_requested = True
        link = emu.links[0]
        source = link.remote
        datagrams = [d for k in range(ticks) for d in tick_datagrams(n, k)]
        sent = ticks * n
        out: dict[str, float] = {}
        for name, fast in (("wire fields", link.setpoint_fields), ("message path", None)):
            link.setpoint_fields = fast
            best = math.inf
            for _ in range(repeat):
                before = emu.stats.setpoints_received
                c0 = time.process_time()
                for d in datagrams:
                    link.on_bytes(d, source)
                best = min(best, time.process_time() - c0)
                assert emu.stats.setpoints_received - before == sent, "setpoints lost"
            out[name] = 1e6 * best / sent
        return out
    finally:
        await emu.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--vehicles", type=int, default=250)
    parser.add_argument("--ticks", type=int, default=200)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--base-port", type=int, default=31000)
    args = parser.parse_args()
    r = asyncio.run(measure(args.vehicles, args.ticks, args.repeat, args.base_port))
    wire, message = r["wire fields"], r["message path"]
    print(f"{args.vehicles} vehicles, {args.ticks} ticks, shared link, 1400-byte datagrams")
    print(f"{'path':>14} {'us/setpoint':>12} {'core % at 1000 veh x 20 Hz':>28}")
    for name, us in (("wire fields", wire), ("message path", message)):
        print(f"{name:>14} {us:>12.2f} {us * 20_000 / 1e4:>28.1f}")
    print(f"the wire-field path costs {wire / message:.0%} of the message path")


if __name__ == "__main__":
    main()
