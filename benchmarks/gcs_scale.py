"""How far does the ground station scale? The GCS flies N emulated vehicles at 20 Hz, real time.

The emulator runs as separate `sim-vehicle` processes (one shared-UDP link of at most
``--per-link`` vehicles each, 250 by default, so above that the GCS holds several links, each
its own sysid space); this process runs only the ground station. With two or more CPUs the
ground station (or the MAVSDK controller) is pinned to CPU 0 and the emulators to CPU 1
(``--no-pin`` leaves it to the scheduler), so neither preempts the other's loop. For each N the
swarm is brought up (OFFBOARD, arm, climb) and then flown for ``--duration`` seconds of a
random crossing; the figures cover that flight phase only:

- setpoint rate reached per vehicle (Hz; 20 means no tick skipped anybody),
- p50 / p99 / max tick time (wall ms of work per control tick),
- late ticks (a tick whose work ran into the next one),
- CPU % (process time / wall time of the controller's process; 100 = one core),
- recv %: setpoints the emulated autopilots counted as received, of all the GCS wrote (every
  phase; each `sim-vehicle` prints its count at exit),
- emu CPU %: the emulator processes' CPU over their whole life (100 = one core),
- up s: bring-up wall time (discovery, streams, arm, climb; MAVSDK: discovery only).

``--peer mavsdk``: at each N, the MAVSDK controller of ``benchmarks/mavsdk_peer.py`` (constant
velocity setpoints at 20 Hz and a position subscription per vehicle, nothing else) runs on
fresh emulators of the same N, and a cost-growth table follows: CPU % per vehicle of both, their
ratio, the GCS's tick p50/p99, setpoints received per second per vehicle, and the law step.

Target: 200 vehicles at 20 Hz with p99 tick < 25 ms and no late ticks.

``--web``: each N is flown twice, without and then with the live web map (``gcs fly --web``)
served from the same loop to one WebSocket client in another process, so the map's cost shows
as the difference between the two rows (target: < 5 % at 200 vehicles); the web row also gives
the push rate and the wall ms of each push's own work.

    python benchmarks/gcs_scale.py                  # N = 10 50 100 200 500
    python benchmarks/gcs_scale.py --sizes 200 --duration 20
    python benchmarks/gcs_scale.py --sizes 250 --pymavlink-setpoints --coalesce 1400
    python benchmarks/gcs_scale.py --sizes 200 --duration 20 --web
    python benchmarks/gcs_scale.py --sizes 10 100 250 500 1000 --peer mavsdk
    python benchmarks/gcs_scale.py --sizes 1000 --coalesce 1400 --emulator-coalesce --uvloop
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from gcs.scenario.model import Scenario
from gcs.scenario.random_crossings import random_crossing
from gcs.scenario.saving import save_scenario
from gcs.swarm.flight import SwarmFlight, flight_station
from gcs.swarm.options import SETPOINT_KINDS, FlightError, FlightOptions
from gcs.web.access import WebAddress
from gcs.web.live import LiveFlights
from gcs.web.server import MapServer
from sim_vehicle_stub.process import start_sim_vehicle, stop_sim_vehicle
from swarm_base.clock import SimClock

#: vehicles per emulator process and per GCS link (--per-link); a link is one sysid space
PER_LINK = 250
#: (controller CPUs, emulator CPUs) when --pin: the GCS or MAVSDK controller on one core, the
#: emulators on the other, so neither preempts the other's loop (None: not pinned)
PINNING: tuple[set[int], set[int]] | None = None

# a page stand-in: takes every frame the map pushes, prints how many and how many bytes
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


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def split_links(scenario: Scenario) -> tuple[Scenario, list[Scenario]]:
    """The GCS scenario (sysid 255*k + j for vehicle j of link k) and one per emulator."""
    vehicles = scenario.vehicles
    chunks = [vehicles[k : k + PER_LINK] for k in range(0, len(vehicles), PER_LINK)]
    gcs_vehicles = []
    per_link = []
    for k, chunk in enumerate(chunks):
        local = [replace(v, sysid=j + 1) for j, v in enumerate(chunk)]
        per_link.append(replace(scenario, vehicles=local))
        gcs_vehicles += [replace(v, sysid=255 * k + j + 1) for j, v in enumerate(chunk)]
    return replace(scenario, vehicles=gcs_vehicles), per_link


#: pass --coalesce to the emulators (set by --emulator-coalesce)
EMULATOR_EXTRA: list[str] = []
#: GLOBAL_POSITION_INT rate the ground station asks for (--global-rate; None: 20 Hz)
GLOBAL_RATE_HZ: float | None = None
SETPOINT = "auto"  # gcs fly --setpoint: PX4 emulators get position + velocity by default


def start_emulator(scenario_dir: Path, port: int) -> subprocess.Popen[str]:
    proc = start_sim_vehicle(
        *("--scenario", str(scenario_dir), "--flavour", "px4", "--transport", "shared-udp"),
        *("--base-port", str(port), "--boot-time", "1", *EMULATOR_EXTRA),
    )
    if PINNING is not None:
        os.sched_setaffinity(proc.pid, PINNING[1])
    return proc


def stop_emulators(procs: list[subprocess.Popen[str]]) -> list[dict]:
    """SIGTERM every emulator at once, then read each one's exit ``stats`` line."""
    for p in procs:
        p.terminate()
    return [s for s in (stop_sim_vehicle(p) for p in procs) if s]


async def fly_gcs(
    scenario: Scenario,
    ports: list[int],
    duration_s: float,
    web: bool = False,
    fast: bool = True,
    coalesce: int = 0,
) -> dict:
    options = FlightOptions(
        fast_setpoints=fast,
        rate_hz=20.0,
        flight_timeout_s=duration_s,
        discovery_timeout_s=60.0,
        bringup_timeout_s=240.0,
        on_stop="land",
        # the figures are about the loop, not about starting on the centimetre
        settle_tolerance_m=0.2,
        settle_speed_mps=0.2,
        command_timeout_wall_s=1.5,  # hundreds of bring-ups share two cores with emulators
        global_position_hz=GLOBAL_RATE_HZ,
        setpoint=SETPOINT,
    )
    station = flight_station(scenario, SimClock(1.0), options)
    live = LiveFlights() if web else None
    server = MapServer(WebAddress("127.0.0.1", 0), live=live) if live is not None else None
    drain: subprocess.Popen[str] | None = None
    web_t0 = web_s = 0.0
    try:
        if server is not None:
            url = await server.start()
            web_t0 = time.monotonic()
            drain = subprocess.Popen(
                [sys.executable, "-c", DRAIN, f"{url}ws"], stdout=subprocess.PIPE, text=True
            )
        for p in ports:
            link = await station.add_link(f"udpin:127.0.0.1:{p}")
            link.coalesce_bytes = coalesce  # type: ignore[attr-defined]
        flight = SwarmFlight(
            scenario,
            "priority",
            station,
            options=options,
            observer=live,
            say=lambda _text: None,
        )
        result = await flight.run()
    finally:
        if server is not None:
            web_s = time.monotonic() - web_t0
            await server.close()
        await station.close()
    figures = dict(result.record.extra["flight_phase"])
    figures["error"] = result.error or (result.messages[-1] if result.messages else None)
    if server is not None and drain is not None:
        out, _ = drain.communicate(timeout=30)
        msgs, size = (int(x) for x in (out.split() or ["0", "0"]))
        push = sorted(server.push_ms)
        figures["web"] = {
            "frames": msgs,
            "kb_per_frame": size / max(1, msgs) / 1e3,
            "push_hz": server.pushes / max(1e-9, web_s),
            "push_ms_p50": push[len(push) // 2] if push else float("nan"),
            "push_ms_p99": push[min(len(push) - 1, int(0.99 * len(push)))]
            if push
            else float("nan"),
            # the pushes' own work as a share of the loop's wall time while the map served
            "push_share_pct": 100.0 * sum(push) / 1e3 / max(1e-9, web_s),
        }
    return figures


def run_size(
    n: int, duration_s: float, seed: int, web: bool = False, fast: bool = True, coalesce: int = 0
) -> dict:
    gcs_scenario, per_link = split_links(random_crossing(n, seed=seed))
    procs: list[subprocess.Popen[str]] = []
    with tempfile.TemporaryDirectory(prefix="gcs-scale-") as tmp:
        try:
            ports = _start_emulators(per_link, Path(tmp), procs)
            t0 = time.monotonic()
            figures = asyncio.run(fly_gcs(gcs_scenario, ports, duration_s, web, fast, coalesce))
            figures["total_wall_s"] = time.monotonic() - t0
        finally:
            emulated = stop_emulators(procs)
    figures["n"] = n
    figures["emulators"] = emulated
    figures["links"] = len(per_link)
    return figures


def run_mavsdk(n: int, duration_s: float, seed: int, api: str = "asyncio") -> dict:
    """The MAVSDK controller (benchmarks/mavsdk_peer.py) on fresh emulators of the same N."""
    _, per_link = split_links(random_crossing(n, seed=seed))
    procs: list[subprocess.Popen[str]] = []
    with tempfile.TemporaryDirectory(prefix="gcs-scale-mavsdk-") as tmp:
        try:
            ports = _start_emulators(per_link, Path(tmp), procs)
            pin = [] if PINNING is None else ["taskset", "-c", ",".join(map(str, PINNING[0]))]
            peer = subprocess.run(
                [*pin, sys.executable, str(Path(__file__).with_name("mavsdk_peer.py")),
                 "--n", str(n), "--duration", str(duration_s), "--api", api,
                 "--ports", *map(str, ports)],
                capture_output=True, text=True, timeout=duration_s + 300,
            )  # fmt: skip
        finally:
            emulated = stop_emulators(procs)
    lines = peer.stdout.strip().splitlines()
    figures = json.loads(lines[-1]) if lines else {"error": peer.stderr[-500:]}
    figures.update(n=n, links=len(per_link), emulators=emulated)
    return figures


def _start_emulators(
    per_link: list[Scenario], tmp: Path, procs: list[subprocess.Popen[str]]
) -> list[int]:
    ports = []
    for k, sc in enumerate(per_link):
        d = save_scenario(sc, tmp / f"link{k}").parent
        port = _free_udp_port()
        ports.append(port)
        procs.append(start_emulator(d, port))
    return ports


def _received(f: dict) -> float | None:
    """Share of the setpoints written that the emulated autopilots counted (None: unknown)."""
    emulated = f["emulators"]
    sent = f.get("setpoints_sent_total") or 0
    if not sent or len(emulated) != f["links"]:
        return None
    return sum(e["setpoints_received"] for e in emulated) / sent


def _row(f: dict, label: str) -> str:
    got = _received(f)
    emu_cpu = sum(e["cpu_pct"] for e in f["emulators"])
    up = f.get("bringup_wall_s", f.get("discovery_s"))
    return (
        f"{f['n']:>5} {label:>11} {f['links']:>5} {f['setpoint_hz_per_vehicle']:>12.2f} "
        f"{f['tick_ms_p50']:>7.2f} {f['tick_ms_p99']:>7.2f} {f['tick_ms_max']:>7.2f} "
        f"{f['late_ticks']:>5}/{f['ticks']:<5} {f['cpu_pct']:>9.1f} "
        + (f"{100.0 * got:>7.2f}" if got is not None else f"{'n/a':>7}")
        + f" {emu_cpu:>9.1f} "
        + (f"{up:>8.1f}" if up is not None else f"{'n/a':>8}")
    )


def _growth_table(rows: dict[int, dict[str, dict]], peers: list[str]) -> None:
    """Cost per vehicle against N, ground station beside MAVSDK, and the law step alone."""
    from law_step import time_steps  # benchmarks/law_step.py, beside this script

    from gcs.control.config import LawConfig

    print()
    print("cost growth (flight phase; CPU % of one core per vehicle; setpoints received/s per")
    print("vehicle, counted by the emulators; MAVSDK's offboard plugin adds its own re-sends)")
    head = f"{'N':>5} {'GCS %/veh':>10}"
    for peer in peers:
        head += f" {peer + ' %/veh':>17} {'ratio':>6}"
    head += f" {'GCS p50':>8} {'GCS p99':>8} {'GCS recv/s':>11}"
    for peer in peers:
        head += f" {peer + ' recv/s':>18}"
    print(head + f" {'law ms':>7}")

    def recv_rate(f: dict | None) -> str:
        got = _received(f) if f and "setpoint_hz_per_vehicle" in f else None
        return f"{f['setpoint_hz_per_vehicle'] * got:.2f}" if f and got is not None else "n/a"

    for n, by in rows.items():
        g = by.get("gcs")
        g_pv = g["cpu_pct"] / n if g else None
        line = f"{n:>5} " + (f"{g_pv:>10.3f}" if g_pv is not None else f"{'n/a':>10}")
        for peer in peers:
            m = by.get(peer)
            m_pv = m["cpu_pct"] / n if m else None
            line += f" {m_pv:>17.3f}" if m_pv is not None else f" {'n/a':>17}"
            line += f" {m_pv / g_pv:>6.2f}" if g_pv and m_pv else f" {'n/a':>6}"
        line += f" {g['tick_ms_p50']:>8.2f} {g['tick_ms_p99']:>8.2f}" if g else f" {'':>17}"
        line += f" {recv_rate(g):>11}"
        for peer in peers:
            line += f" {recv_rate(by.get(peer)):>18}"
        law_ms = 1e3 * time_steps(n, "kdtree", 20, LawConfig())[0]
        print(line + f" {law_ms:>7.2f}")
    print("ratio: the peer's CPU per vehicle over the ground station's (the goal is >= 5)")


def main() -> None:
    global PER_LINK, PINNING, GLOBAL_RATE_HZ, SETPOINT
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 50, 100, 200, 500])
    parser.add_argument("--duration", type=float, default=15.0, help="seconds of flight per N")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--pymavlink-setpoints",
        action="store_true",
        help="encode setpoints one pymavlink message at a time (default: swarm_base.wire.codec)",
    )
    parser.add_argument(
        "--coalesce",
        type=int,
        default=0,
        metavar="BYTES",
        help="join setpoints to one address into datagrams of up to BYTES (0: one per packet)",
    )
    parser.add_argument(
        "--web", action="store_true", help="fly each N again with the web map and one client"
    )
    parser.add_argument(
        "--peer",
        action="append",
        choices=["mavsdk", "mavsdk-sync"],
        help="also run the MAVSDK controller (benchmarks/mavsdk_peer.py; mavsdk: its asyncio"
        " API, mavsdk-sync: the native calls) at each N, then print the cost-growth table;"
        " may be given twice",
    )
    parser.add_argument(
        "--emulator-coalesce",
        action="store_true",
        help="the emulators batch each wake-up's telemetry of all their vehicles into shared"
        " datagrams (sim-vehicle --coalesce: a router or mesh radio that batches)",
    )
    parser.add_argument(
        "--global-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="GLOBAL_POSITION_INT rate the ground station asks for (gcs fly --global-rate;"
        " default: the 20 Hz control rate; the law flies on LOCAL_POSITION_NED)",
    )
    parser.add_argument(
        "--setpoint",
        choices=SETPOINT_KINDS,
        default="auto",
        help="what the ground station sends (gcs fly --setpoint; auto: position + velocity "
        "to the PX4 emulators)",
    )
    parser.add_argument(
        "--per-link",
        type=int,
        default=250,
        metavar="N",
        help="vehicles per emulator process and GCS link (1..255, default 250)",
    )
    parser.add_argument(
        "--uvloop",
        action="store_true",
        help="run the ground station on uvloop (pip install uvloop; not a dependency: it"
        " measured slower, as its UDP transport cannot read a socket's datagrams in batches)",
    )
    parser.add_argument(
        "--pin",
        action=argparse.BooleanOptionalAction,
        default=(os.cpu_count() or 1) >= 2,
        help="controller on CPU 0, emulators on CPU 1 (default: on with two or more CPUs)",
    )
    args = parser.parse_args()
    if args.emulator_coalesce:
        EMULATOR_EXTRA.append("--coalesce")
    GLOBAL_RATE_HZ = args.global_rate
    SETPOINT = args.setpoint
    if not 1 <= args.per_link <= 255:
        parser.error("--per-link must be 1..255 (a link is one sysid space)")
    PER_LINK = args.per_link
    if args.uvloop:
        try:
            import uvloop  # type: ignore[import-not-found]
        except ImportError:
            parser.error("--uvloop needs uvloop installed (pip install uvloop)")
        asyncio.set_event_loop_policy(uvloop.EventLoopPolicy())
    if args.pin:
        PINNING = ({0}, {1})
        os.sched_setaffinity(0, PINNING[0])
    header = (
        f"{'N':>5} {'who':>11} {'links':>5} {'setpt Hz/veh':>12} {'p50 ms':>7} {'p99 ms':>7} "
        f"{'max ms':>7} {'late/ticks':>11} {'CPU %':>9} {'recv %':>7} {'emu CPU %':>9}"
        f" {'up s':>8}"
    )
    print(header)
    rows: dict[int, dict[str, dict]] = {}
    for n in args.sizes:
        rows[n] = {}
        for web in (False, True) if args.web else (False,):
            label = "gcs+web" if web else "gcs"
            try:
                fast = not args.pymavlink_setpoints
                f = run_size(n, args.duration, args.seed, web, fast, args.coalesce)
            except FlightError as exc:  # a size this machine cannot bring up is a figure too
                print(f"{n:>5} {label:>11} not measured: bring-up failed: {exc}", flush=True)
                continue
            missing = [
                k for k in ("setpoint_hz_per_vehicle", "tick_ms_p50", "cpu_pct") if f[k] is None
            ]
            if missing:
                print(
                    f"{n:>5} {label:>11} not measured: no flight-phase ticks"
                    f" ({', '.join(missing)}): {f['error']}"
                )
                continue
            rows[n][label] = f
            print(_row(f, label), flush=True)
            if web:
                w = f["web"]
                print(
                    f"{'':>5} web map: {w['frames']} frames to the client, "
                    f"{w['kb_per_frame']:.1f} kB each, {w['push_hz']:.1f} pushes/s, push work "
                    f"p50 {w['push_ms_p50']:.2f} ms p99 {w['push_ms_p99']:.2f} ms, "
                    f"{w['push_share_pct']:.2f} % of the loop's wall time",
                    flush=True,
                )
        for peer in args.peer or []:
            api = "sync" if peer == "mavsdk-sync" else "asyncio"
            m = run_mavsdk(n, args.duration, args.seed, api)
            if "error" in m:
                print(f"{n:>5} {peer:>11} not measured: {m['error']}", flush=True)
            else:
                rows[n][peer] = m
                print(_row(m, peer), flush=True)
    if args.peer:
        _growth_table(rows, args.peer)


if __name__ == "__main__":
    main()
