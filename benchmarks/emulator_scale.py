"""How many emulated vehicles one process keeps in real time (a measurement, not a test).

For each N the emulator runs N PX4-flavour vehicles (per-vehicle UDP links on loopback, default
telemetry rates, all armed and taking off / holding unless --on-ground) for a while, then
prints the physics rate and telemetry rate reached against those asked, and the process CPU
share. MAVLink sysids
are 1..255 per network, so N > 255 runs several emulators (networks) in the same process and
event loop. Nobody listens on the GCS ports; the kernel drops the datagrams, as it would for a
GCS that is not running, so this measures the emulator alone.

    python benchmarks/emulator_scale.py [--counts 10 100 500 1000] [--seconds 8]

With ``--speedup S`` the emulators run S times faster than real time and ``--position-hz R``
asks every vehicle for GLOBAL_POSITION_INT at R Hz (as a GCS would with
MAV_CMD_SET_MESSAGE_INTERVAL); the table then also shows the position rate each vehicle
reached, in simulated seconds, over all vehicles (slowest / mean). "thinned %" is the share of
loop wake-ups so far behind that the emulator built telemetry once instead of every step.

    python benchmarks/emulator_scale.py --counts 5 50 --speedup 10 --position-hz 25
"""

from __future__ import annotations

import argparse
import asyncio
import math
import time

from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.telemetry import COLUMN, GLOBAL_POSITION_INT, PX4_DEFAULT_HZ
from sim_vehicle_stub.vehicles import grid_setups
from swarm_base.clock import SimClock

MAX_PER_NETWORK = 250
PHYSICS_HZ = 100.0


async def measure(
    n: int,
    seconds: float,
    warmup: float,
    base_port: int,
    flying: bool,
    speedup: float = 1.0,
    position_hz: float | None = None,
) -> dict[str, float]:
    """Run ``n`` vehicles for ``seconds`` wall seconds (after ``warmup``) and measure them."""
    clock = SimClock(speedup)
    emulators = []
    left, port = n, base_port
    while left > 0:
        k = min(left, MAX_PER_NETWORK)
        emulators.append(
            Emulator(
                grid_setups(k, spacing_m=4.0),
                flavour="px4",
                base_port=port,
                boot_time_s=0.0,
                clock=clock,
            )
        )
        port += k
        left -= k
    for emu in emulators:
        await emu.start()
        if flying:  # arm and take off every vehicle (in-process, no MAVLink) so all fly
            for ap in emu.autopilots:
                ap.cmd_arm(True, True, emu.clock.now(), [])
                ap.cmd_takeoff(math.nan, emu.clock.now(), [])
        if position_hz is not None:
            assert emu.telemetry is not None
            for i in range(len(emu.autopilots)):
                emu.telemetry.set_interval(i, GLOBAL_POSITION_INT, 1.0 / position_hz)
    pos_col = COLUMN[GLOBAL_POSITION_INT]
    try:
        await asyncio.sleep(warmup)
        steps0 = [e.stats.physics_steps for e in emulators]  # measure from here on
        msgs0 = [e.stats.telemetry_messages for e in emulators]
        skipped0 = sum(e.stats.skipped_sim_s for e in emulators)
        wakes0 = [(e.stats.loop_iterations, e.stats.thinned_wakeups) for e in emulators]
        pos0 = [e.telemetry.sent[:, pos_col].copy() for e in emulators if e.telemetry]
        sim0 = clock.now()
        wall0, cpu0 = time.monotonic(), time.process_time()
        await asyncio.sleep(seconds)
        sim1 = clock.now()
        wall1, cpu1 = time.monotonic(), time.process_time()
        pos1 = [e.telemetry.sent[:, pos_col].copy() for e in emulators if e.telemetry]
        wakes = sum(
            e.stats.loop_iterations - w0 for e, (w0, _) in zip(emulators, wakes0, strict=True)
        )
        thinned = sum(
            e.stats.thinned_wakeups - t0 for e, (_, t0) in zip(emulators, wakes0, strict=True)
        )
    finally:
        for emu in emulators:
            await emu.stop()
    sim_elapsed = sim1 - sim0
    physics = [
        (e.stats.physics_steps - s0) / sim_elapsed for e, s0 in zip(emulators, steps0, strict=True)
    ]
    telemetry = sum(e.stats.telemetry_messages - m0 for e, m0 in zip(emulators, msgs0, strict=True))
    rates = PX4_DEFAULT_HZ | ({} if position_hz is None else {GLOBAL_POSITION_INT: position_hz})
    asked = n * sum(rates.values())
    pos_rates = [(b - a) / sim_elapsed for a, b in zip(pos0, pos1, strict=True)]
    return {
        "pos_hz_min": float(min(r.min() for r in pos_rates)),
        "pos_hz_mean": float(sum(r.sum() for r in pos_rates) / n),
        "n": n,
        "physics_hz": min(physics),
        "telemetry_per_s": telemetry / sim_elapsed,
        "telemetry_asked": asked,
        "cpu_pct": 100.0 * (cpu1 - cpu0) / (wall1 - wall0),
        "skipped_s": sum(e.stats.skipped_sim_s for e in emulators) - skipped0,
        "thinned_pct": 100.0 * thinned / max(1, wakes),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[10, 100, 500, 1000])
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--warmup", type=float, default=2.0)
    parser.add_argument("--base-port", type=int, default=30000)
    parser.add_argument("--on-ground", action="store_true", help="leave the vehicles disarmed")
    parser.add_argument("--speedup", type=float, default=1.0, help="simulated/wall time ratio")
    parser.add_argument("--position-hz", type=float, default=None, help="GLOBAL_POSITION_INT Hz")
    args = parser.parse_args()
    rows = [
        asyncio.run(
            measure(
                n,
                args.seconds,
                args.warmup,
                args.base_port,
                not args.on_ground,
                args.speedup,
                args.position_hz,
            )
        )
        for n in args.counts
    ]
    pos_asked = args.position_hz or PX4_DEFAULT_HZ[GLOBAL_POSITION_INT]
    print(f"speedup {args.speedup:g}; rates per simulated second; position asked {pos_asked:g} Hz")
    print(f"{'N':>6} {'physics Hz (asked 100)':>23} {'telemetry msg/s':>16} {'asked':>8} "
          f"{'reached %':>9} {'position Hz min/mean':>21} {'CPU %':>6} "
          f"{'sim s lost':>10} {'thinned %':>9}")  # fmt: skip
    for r in rows:
        reached = 100 * r["telemetry_per_s"] / r["telemetry_asked"]
        pos = f"{r['pos_hz_min']:.1f}/{r['pos_hz_mean']:.1f}"
        print(
            f"{r['n']:>6} {r['physics_hz']:>23.1f} {r['telemetry_per_s']:>16.0f} "
            f"{r['telemetry_asked']:>8.0f} {reached:>9.1f} {pos:>21} "
            f"{r['cpu_pct']:>6.0f} {r['skipped_s']:>10.2f} {r['thinned_pct']:>9.1f}"
        )


if __name__ == "__main__":
    main()
