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
from collections.abc import Callable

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

    pacer = Pacer(args, lambda: positions[0])
    while pacer.running():
        t_work = time.perf_counter()
        for ob in offboard:
            ob.set_velocity_ned(setpoint)
        time.sleep(pacer.done(t_work, len(offboard)))
    pacer.report(len(systems), discovery_s, "sync")
    for m in instances:
        m.destroy()


class Pacer:
    """Fixed-rate ticks after a warm-up, and the measured window's figures (CPU, tick work,
    late ticks, setpoints asked for, positions heard)."""

    def __init__(self, args: argparse.Namespace, positions: Callable[[], int]) -> None:
        self.period = 1.0 / args.rate
        self.positions = positions
        self.start = self.next_t = time.monotonic()
        self.measure_from = self.start + args.warmup
        self.stop_at = self.measure_from + args.duration
        self.cpu0: float | None = None
        self.wall0 = self.start
        self.sent = self.sent0 = self.positions0 = self.late = 0
        self.tick_ms: list[float] = []

    def running(self) -> bool:
        now = time.monotonic()
        if self.cpu0 is None and now >= self.measure_from:
            self.cpu0, self.wall0 = time.process_time(), now
            self.sent0, self.positions0 = self.sent, self.positions()
        return now < self.stop_at

    def done(self, t_work: float, sent: int) -> float:
        """Count a tick whose work began at ``t_work``; returns the seconds to wait."""
        self.sent += sent
        if self.cpu0 is not None:
            self.tick_ms.append(1e3 * (time.perf_counter() - t_work))
        self.next_t += self.period
        wait = self.next_t - time.monotonic()
        if wait <= 0 and self.cpu0 is not None:
            self.late += 1
            self.next_t = time.monotonic()
        return max(0.0, wait)

    def report(self, n: int, discovery_s: float, api: str) -> None:
        wall = time.monotonic() - self.wall0
        cpu = time.process_time() - (self.cpu0 or 0.0)
        ms = np.array(self.tick_ms) if self.tick_ms else np.array([np.nan])
        figures = {
            "n": n,
            "api": api,
            "discovery_s": discovery_s,
            "cpu_pct": 100.0 * cpu / wall,
            "ticks": len(self.tick_ms),
            "late_ticks": self.late,
            "tick_ms_p50": float(np.percentile(ms, 50)),
            "tick_ms_p99": float(np.percentile(ms, 99)),
            "tick_ms_max": float(np.max(ms)),
            "setpoint_hz_per_vehicle": (self.sent - self.sent0) / wall / max(1, n),
            "positions_per_s": (self.positions() - self.positions0) / wall,
            "setpoints_sent_total": self.sent,
        }
        print(json.dumps(figures), flush=True)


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
    pacer = Pacer(args, lambda: positions[0])
    while pacer.running():
        t_work = time.perf_counter()
        await asyncio.gather(*(ob.set_velocity_ned(setpoint) for ob in offboard))
        await asyncio.sleep(pacer.done(t_work, len(offboard)))
    pacer.report(len(systems), discovery_s, "asyncio")
    for r in readers:
        r.cancel()
    for m in instances:
        m.destroy()


if __name__ == "__main__":
    main()
