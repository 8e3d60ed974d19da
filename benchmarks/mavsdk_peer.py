"""The controller a user would otherwise write on MAVSDK 4 (native binding), for comparison.

It does the least a swarm controller must: it finds N vehicles, subscribes to each one's
position, and sends each a constant velocity setpoint (Offboard.set_velocity_ned) at a fixed
rate. No control law, no recording, no safety checks. ``--api asyncio`` (default) is the
``mavsdk.asyncio`` API MAVSDK's examples use (each call goes through an executor thread);
``--api sync`` calls the native binding straight from one thread, the cheapest way MAVSDK
offers. MAVSDK tells systems apart by sysid alone, so it gets one Mavsdk instance per link
(one link carries at most 255 vehicles). MAVSDK's offboard plugin also re-sends the last
setpoint by itself, so the vehicles receive more setpoints than this script asks for.

Run by ``benchmarks/gcs_scale.py --peer mavsdk``, against the same emulator processes the
ground station flew. The last stdout line is JSON with the measured-window figures:

    python benchmarks/mavsdk_peer.py --n 200 --ports 40001 40002 --duration 15
"""

from __future__ import annotations

import argparse
import asyncio
import json
import threading
import time

import numpy as np
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw
from mavsdk.plugins.telemetry import Telemetry


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, required=True, help="vehicles to find")
    parser.add_argument("--ports", type=int, nargs="+", required=True, help="udpin ports")
    parser.add_argument("--duration", type=float, default=15.0, help="measured seconds")
    parser.add_argument("--warmup", type=float, default=2.0, help="streaming before measuring")
    parser.add_argument("--rate", type=float, default=20.0, help="setpoints per vehicle per s")
    parser.add_argument("--discovery-timeout", type=float, default=90.0)
    parser.add_argument("--api", choices=["asyncio", "sync"], default="asyncio")
    args = parser.parse_args()
    if args.api == "asyncio":
        asyncio.run(run_asyncio(args))
        return

    instances = []
    for port in args.ports:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        mavsdk = Mavsdk(config)
        mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        instances.append(mavsdk)
    t0 = time.monotonic()
    while sum(m.system_count() for m in instances) < args.n:
        if time.monotonic() - t0 > args.discovery_timeout:
            found = sum(m.system_count() for m in instances)
            print(json.dumps({"error": f"found {found} of {args.n} vehicles"}))
            return
        time.sleep(0.2)
    discovery_s = time.monotonic() - t0
    systems = [s for m in instances for s in m.get_systems()][: args.n]

    positions = [0]
    lock = threading.Lock()

    def on_position(_pos: object, _user: object) -> None:
        with lock:
            positions[0] += 1

    telemetry = [Telemetry(s) for s in systems]
    for tel in telemetry:
        tel.subscribe_position(on_position)
    offboard = [Offboard(s) for s in systems]
    setpoint = VelocityNedYaw(0.0, 0.0, 0.0, 0.0)

    period = 1.0 / args.rate
    sent = 0
    tick_ms: list[float] = []
    late = 0
    start = time.monotonic()
    measure_from = start + args.warmup
    stop_at = measure_from + args.duration
    cpu0 = wall0 = None
    positions0 = sent0 = 0
    next_t = start
    while True:
        now = time.monotonic()
        if now >= stop_at:
            break
        if cpu0 is None and now >= measure_from:
            cpu0, wall0, positions0, sent0 = time.process_time(), now, positions[0], sent
        t_work = time.perf_counter()
        for ob in offboard:
            ob.set_velocity_ned(setpoint)
        sent += len(offboard)
        if cpu0 is not None:
            tick_ms.append(1e3 * (time.perf_counter() - t_work))
        next_t += period
        wait = next_t - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        elif cpu0 is not None:
            late += 1
            next_t = time.monotonic()
    wall = time.monotonic() - (wall0 or start)
    cpu = time.process_time() - (cpu0 or 0.0)
    _report(len(systems), discovery_s, cpu, wall, tick_ms, late, sent, sent0,
            positions[0] - positions0, "sync")  # fmt: skip
    for m in instances:
        m.destroy()


def _report(
    n: int,
    discovery_s: float,
    cpu: float,
    wall: float,
    tick_ms: list[float],
    late: int,
    sent: int,
    sent0: int,
    positions: int,
    api: str,
) -> None:
    ms = np.array(tick_ms) if tick_ms else np.array([np.nan])
    print(
        json.dumps(
            {
                "n": n,
                "api": api,
                "discovery_s": discovery_s,
                "cpu_pct": 100.0 * cpu / wall,
                "ticks": len(tick_ms),
                "late_ticks": late,
                "tick_ms_p50": float(np.percentile(ms, 50)),
                "tick_ms_p99": float(np.percentile(ms, 99)),
                "tick_ms_max": float(np.max(ms)),
                "setpoint_hz_per_vehicle": (sent - sent0) / wall / max(1, n),
                "positions_per_s": positions / wall,
                "setpoints_sent_total": sent,
            }
        ),
        flush=True,
    )


async def run_asyncio(args: argparse.Namespace) -> None:
    """The same controller on ``mavsdk.asyncio``, written as MAVSDK's examples write it."""
    from mavsdk.asyncio import ComponentType as AComponentType
    from mavsdk.asyncio import Configuration as AConfiguration
    from mavsdk.asyncio import Mavsdk as AMavsdk
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.offboard import VelocityNedYaw as AVelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    instances = []
    for port in args.ports:
        config = AConfiguration.create_with_component_type(AComponentType.GROUND_STATION)
        mavsdk = AMavsdk(config)
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        instances.append(mavsdk)
    t0 = time.monotonic()
    while sum([await m.system_count() for m in instances]) < args.n:
        if time.monotonic() - t0 > args.discovery_timeout:
            found = sum([await m.system_count() for m in instances])
            print(json.dumps({"error": f"found {found} of {args.n} vehicles"}))
            return
        await asyncio.sleep(0.2)
    discovery_s = time.monotonic() - t0
    systems = [s for m in instances for s in await m.get_systems()][: args.n]
    positions = [0]

    async def count_positions(tel: TelemetryAsync) -> None:
        async for _pos in tel.subscribe_position():
            positions[0] += 1

    readers = [asyncio.create_task(count_positions(TelemetryAsync(s))) for s in systems]
    offboard = [OffboardAsync(s) for s in systems]
    setpoint = AVelocityNedYaw(0.0, 0.0, 0.0, 0.0)
    period = 1.0 / args.rate
    sent = sent0 = positions0 = late = 0
    tick_ms: list[float] = []
    start = time.monotonic()
    measure_from, stop_at = start + args.warmup, start + args.warmup + args.duration
    cpu0 = wall0 = None
    next_t = start
    while (now := time.monotonic()) < stop_at:
        if cpu0 is None and now >= measure_from:
            cpu0, wall0, positions0, sent0 = time.process_time(), now, positions[0], sent
        t_work = time.perf_counter()
        await asyncio.gather(*(ob.set_velocity_ned(setpoint) for ob in offboard))
        sent += len(offboard)
        if cpu0 is not None:
            tick_ms.append(1e3 * (time.perf_counter() - t_work))
        next_t += period
        wait = next_t - time.monotonic()
        if wait > 0:
            await asyncio.sleep(wait)
        elif cpu0 is not None:
            late += 1
            next_t = time.monotonic()
    wall = time.monotonic() - (wall0 or start)
    cpu = time.process_time() - (cpu0 or 0.0)
    _report(len(systems), discovery_s, cpu, wall, tick_ms, late, sent, sent0,
            positions[0] - positions0, "asyncio")  # fmt: skip
    for r in readers:
        r.cancel()
    for m in instances:
        m.destroy()


if __name__ == "__main__":
    main()
