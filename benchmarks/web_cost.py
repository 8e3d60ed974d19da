"""What does the live web map cost the control loop? Tick p99 with and without ``--web``.

``gcs_scale.py --web`` measures the same against emulator processes in real time, but on a
shared, loaded machine 200 vehicles may not even come up there. This script flies the swarm
the way ``gcs demo`` does: the emulator in the same process on a virtual-time loop, so a busy
machine slows the run down but does not change it (bring-up cannot time out for lack of CPU).
The price is speed: 200 emulated vehicles in one Python process run far slower than real time
(on a shared 2-core machine at load 5-9, one 200-vehicle run had not finished bring-up after
30 minutes); use it on an idle machine, or ``gcs_scale.py --web`` where that brings N up.
Each N is flown twice with the same seed, without and with the map served from the loop to one
WebSocket client in another process; printed per run: tick p50/p99/max (wall ms of each
control tick's own work), late ticks, and with the map the push rate, frame size, the wall ms
of each push's own work and its share of the loop's wall time.

    python benchmarks/web_cost.py                   # N = 200, 15 s of flight
    python benchmarks/web_cost.py --sizes 50 200 --duration 20
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from typing import Any

import numpy as np

from gcs.demo import DemoOptions, fly_demo_method, run_on_virtual_time
from gcs.results.run_directory import RunDirectory
from gcs.scenario.random_crossings import random_crossing
from gcs.swarm.options import FlightOptions
from gcs.web.access import WebAddress
from gcs.web.live import LiveFlights
from gcs.web.server import MapServer

DRAIN = """
import asyncio, sys, aiohttp
async def main():
    n = size = 0
    async with aiohttp.ClientSession() as s, s.ws_connect(sys.argv[1], max_msg_size=0) as ws:
        async for msg in ws:
            n += 1; size += len(msg.data)
    print(n, size)
asyncio.run(main())
"""


async def _fly(n: int, duration_s: float, seed: int, web: bool, out: str) -> dict[str, Any]:
    options = DemoOptions(
        speedup=1.0,
        link="shared",
        boot_time_s=1.0,
        flight=FlightOptions(
            flight_timeout_s=duration_s,
            settle_tolerance_m=0.2,
            settle_speed_mps=0.2,
            command_timeout_wall_s=1.5,
            bringup_timeout_s=240.0,
            discovery_timeout_s=60.0,
        ),
    )
    scenario = random_crossing(n, seed=seed)
    live = LiveFlights() if web else None
    server = MapServer(WebAddress("127.0.0.1", 0), live=live) if live is not None else None
    drain = None
    w0 = time.monotonic()
    if server is not None:
        url = await server.start()
        drain = subprocess.Popen(
            [sys.executable, "-c", DRAIN, f"{url}ws"], stdout=subprocess.PIPE, text=True
        )
    try:
        result = await fly_demo_method(
            scenario, "priority", RunDirectory(out), options, observer=live
        )
    finally:
        web_s = time.monotonic() - w0
        if server is not None:
            await server.close()
    fig: dict[str, Any] = dict(result.record.extra["flight_phase"])
    fig["error"] = result.error
    if server is not None and drain is not None:
        text, _ = drain.communicate(timeout=30)
        msgs, size = (int(x) for x in (text.split() or ["0", "0"]))
        push = np.array(server.push_ms) if server.push_ms else np.array([np.nan])
        fig["web"] = {
            "frames": msgs,
            "kb": size / max(1, msgs) / 1e3,
            "hz": server.pushes / web_s,
            "p50": float(np.percentile(push, 50)),
            "p99": float(np.percentile(push, 99)),
            "share": 100.0 * float(np.nansum(push)) / 1e3 / web_s,
        }
    return fig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[200])
    parser.add_argument("--duration", type=float, default=15.0, help="seconds of flight")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    print(f"{'N':>5} {'web':>4} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} {'late/ticks':>11}")
    for n in args.sizes:
        for web in (False, True):
            with tempfile.TemporaryDirectory(prefix="web-cost-") as out:
                f = run_on_virtual_time(_fly(n, args.duration, args.seed, web, out))
            if f["tick_ms_p99"] is None:
                print(f"{n:>5} {'on' if web else 'off':>4} not measured: {f['error']}")
                continue
            print(
                f"{n:>5} {'on' if web else 'off':>4} {f['tick_ms_p50']:>7.2f} "
                f"{f['tick_ms_p99']:>7.2f} {f['tick_ms_max']:>7.2f} "
                f"{f['late_ticks']:>5}/{f['ticks']:<5}",
                flush=True,
            )
            if web:
                w = f["web"]
                print(
                    f"{'':>10} map: {w['frames']} frames to the client, {w['kb']:.1f} kB each, "
                    f"{w['hz']:.1f} pushes/s, push work p50 {w['p50']:.2f} ms p99 "
                    f"{w['p99']:.2f} ms = {w['share']:.2f} % of the loop's wall time",
                    flush=True,
                )


if __name__ == "__main__":
    main()
