"""How many emulated vehicles one process keeps in real time (a measurement, not a test).

For each N the emulator runs N PX4-flavour vehicles (per-vehicle UDP links on loopback, default
telemetry rates, all armed and taking off / holding unless --on-ground) for a while, then
prints the physics rate and telemetry rate reached against those asked, and the process CPU
share. MAVLink sysids
are 1..255 per network, so N > 255 runs several emulators (networks) in the same process and
event loop. Nobody listens on the GCS ports; the kernel drops the datagrams, as it would for a
GCS that is not running, so this measures the emulator alone.

    python benchmarks/emulator_scale.py [--counts 10 100 500 1000] [--seconds 8]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import time

from sim_vehicle_stub.emulator import Emulator, grid_setups
from sim_vehicle_stub.telemetry import PX4_DEFAULT_HZ

MAX_PER_NETWORK = 250
PHYSICS_HZ = 100.0


async def measure(
    n: int, seconds: float, warmup: float, base_port: int, flying: bool
) -> dict[str, float]:
    emulators = []
    left, port = n, base_port
    while left > 0:
        k = min(left, MAX_PER_NETWORK)
        emulators.append(
            Emulator(grid_setups(k, spacing_m=4.0), flavor="px4", base_port=port, boot_time_s=0.0)
        )
        port += k
        left -= k
    for emu in emulators:
        await emu.start()
        if flying:  # arm and take off every vehicle (in-process, no MAVLink) so all fly
            for ap in emu.autopilots:
                ap.cmd_arm(True, True, emu.clock.now(), [])
                ap.cmd_takeoff(math.nan, emu.clock.now(), [])
    try:
        await asyncio.sleep(warmup)
        steps0 = [e.stats.physics_steps for e in emulators]  # measure from here on
        msgs0 = [e.stats.telemetry_messages for e in emulators]
        skipped0 = sum(e.stats.skipped_sim_s for e in emulators)
        sim0 = emulators[0].clock.now()
        wall0, cpu0 = time.monotonic(), time.process_time()
        await asyncio.sleep(seconds)
        sim1 = emulators[0].clock.now()
        wall1, cpu1 = time.monotonic(), time.process_time()
    finally:
        for emu in emulators:
            await emu.stop()
    sim_elapsed = sim1 - sim0
    physics = [
        (e.stats.physics_steps - s0) / sim_elapsed for e, s0 in zip(emulators, steps0, strict=True)
    ]
    telemetry = sum(e.stats.telemetry_messages - m0 for e, m0 in zip(emulators, msgs0, strict=True))
    asked = n * sum(PX4_DEFAULT_HZ.values())
    return {
        "n": n,
        "physics_hz": min(physics),
        "telemetry_per_s": telemetry / sim_elapsed,
        "telemetry_asked": asked,
        "cpu_pct": 100.0 * (cpu1 - cpu0) / (wall1 - wall0),
        "skipped_s": sum(e.stats.skipped_sim_s for e in emulators) - skipped0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[10, 100, 500, 1000])
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--warmup", type=float, default=2.0)
    parser.add_argument("--base-port", type=int, default=30000)
    parser.add_argument("--on-ground", action="store_true", help="leave the vehicles disarmed")
    args = parser.parse_args()
    rows = [
        asyncio.run(measure(n, args.seconds, args.warmup, args.base_port, not args.on_ground))
        for n in args.counts
    ]
    print(f"{'N':>6} {'physics Hz (asked 100)':>23} {'telemetry msg/s':>16} {'asked':>8} "
          f"{'reached %':>9} {'CPU %':>6} {'sim s lost':>10}")  # fmt: skip
    for r in rows:
        reached = 100 * r["telemetry_per_s"] / r["telemetry_asked"]
        print(
            f"{r['n']:>6} {r['physics_hz']:>23.1f} {r['telemetry_per_s']:>16.0f} "
            f"{r['telemetry_asked']:>8.0f} {reached:>9.1f} "
            f"{r['cpu_pct']:>6.0f} {r['skipped_s']:>10.2f}"
        )


if __name__ == "__main__":
    main()
