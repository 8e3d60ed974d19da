"""`gcs demo`: the emulator in-process on loopback, flown by the real ground station.

For each method a fresh ``sim_vehicle_stub.Emulator`` boots one vehicle per scenario entry at
its start point (on the ground below it) with its battery, on OS-chosen free loopback ports; the
ground station connects through the same link code a real flight uses (``gcs.link.transport.link``),
flies the scenario with ``SwarmFlight`` and writes ``<method>.tlog``. Emulator and ground station
share one ``SimClock``, so ``--speedup`` makes both run faster together. ``gcs demo`` runs on a
``VirtualTimeLoop`` (``run_on_virtual_time``) so that CPU load does not change the flight.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from gcs.results.run_directory import RunDirectory
from gcs.results.tlog_writer import TlogWriter
from gcs.scenario.model import Scenario
from gcs.swarm.flight import SwarmFlight, flight_station
from gcs.swarm.options import FlightOptions, FlightResult
from sim_vehicle_stub.emulator import TCP_PORT_STEP, Emulator
from sim_vehicle_stub.faults import FaultConfig
from sim_vehicle_stub.vehicles import VehicleSetup
from swarm_base.clock import SimClock
from swarm_base.virtual_time import new_virtual_time_loop

T = TypeVar("T")

FLAVOURS = ("px4", "ardupilot")
LINK_LAYOUTS = ("per-vehicle", "shared")
LOOPBACK = "127.0.0.1"


@dataclass
class DemoOptions:
    """How the in-process demo is set up (the flight itself: ``FlightOptions``)."""

    speedup: float = 1.0
    flavour: str = "px4"
    link: str = "per-vehicle"  # one GCS link per vehicle, or one UDP link for every sysid
    signing_key: bytes | None = None
    boot_time_s: float | None = None  # None: the emulator's realistic default per flavour
    faults: FaultConfig | None = None
    flight: FlightOptions = field(default_factory=FlightOptions)
    #: sysid -> metres a vehicle's home AMSL altitude is off the scenario's ground, as real
    #: GPS altitudes are (tens of metres): heights must still be flown above its own home
    home_alt_offsets_m: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.flavour not in FLAVOURS:
            raise ValueError(f"flavour must be one of {FLAVOURS}, got {self.flavour!r}")
        if self.link not in LINK_LAYOUTS:
            raise ValueError(f"link must be one of {LINK_LAYOUTS}, got {self.link!r}")
        if not self.speedup > 0:
            raise ValueError(f"speedup must be > 0, got {self.speedup}")


def emulator_setups(
    scenario: Scenario, home_alt_offsets_m: dict[int, float] | None = None
) -> list[VehicleSetup]:
    """One emulated vehicle per scenario entry, on the ground (z = 0) below its start point,
    its home AMSL altitude off by ``home_alt_offsets_m[sysid]`` metres where given."""
    offsets = home_alt_offsets_m or {}
    starts = np.array([s.start for s in scenario.vehicles], dtype=float)
    ground = starts.copy()
    ground[:, 2] = 0.0
    lat, lon, alt = scenario.origin.to_geodetic(ground)
    return [
        VehicleSetup(
            sysid=s.sysid,
            lat_deg=float(lat[k]),
            lon_deg=float(lon[k]),
            alt_m=float(alt[k]) + offsets.get(s.sysid, 0.0),
            battery_pct=float(s.battery_pct),
        )
        for k, s in enumerate(scenario.vehicles)
    ]


def free_port_block(count: int, step: int, kind: int) -> int:
    """A base port such that base + step*k (k < count) are all free on loopback now."""
    for _ in range(200):
        with socket.socket(socket.AF_INET, kind) as probe:
            probe.bind((LOOPBACK, 0))
            base = int(probe.getsockname()[1])
        if base + step * (count - 1) > 65535:
            continue
        held: list[socket.socket] = []
        try:
            for k in range(count):
                s = socket.socket(socket.AF_INET, kind)
                held.append(s)
                s.bind((LOOPBACK, base + step * k))
            return base
        except OSError:
            continue
        finally:
            for s in held:
                s.close()
    raise RuntimeError(f"no block of {count} free ports found on {LOOPBACK}")


def connection_plan(n: int, flavour: str, layout: str) -> tuple[str, int, list[str]]:
    """(emulator transport, emulator base port, GCS connection strings) on free ports."""
    if layout == "shared":
        base = free_port_block(1, 1, socket.SOCK_DGRAM)
        return "shared-udp", base, [f"udpin:{LOOPBACK}:{base}"]
    if flavour == "ardupilot":
        base = free_port_block(n, TCP_PORT_STEP, socket.SOCK_STREAM)
        return "tcp", base, [f"tcp:{LOOPBACK}:{base + TCP_PORT_STEP * k}" for k in range(n)]
    base = free_port_block(n, 1, socket.SOCK_DGRAM)
    return "udp", base, [f"udpin:{LOOPBACK}:{base + k}" for k in range(n)]


def run_on_virtual_time(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(main)`` on a ``VirtualTimeLoop``: the in-process demo then flies the same
    on an idle or a loaded machine (wall-clock scheduling no longer shifts simulated time)."""
    with asyncio.Runner(loop_factory=new_virtual_time_loop) as runner:
        return runner.run(main)


async def fly_demo_method(
    scenario: Scenario,
    method: str,
    run_dir: RunDirectory,
    options: DemoOptions,
    *,
    view: Any = None,
    observer: Any = None,
    on_emulator: Callable[[Emulator, SwarmFlight], Any] | None = None,
) -> FlightResult:
    """Boot a fresh emulator for ``scenario``, fly ``method`` over MAVLink, log to the run dir.

    ``on_emulator(emulator, flight)`` is called once both run (tests inject faults with it);
    if it returns a coroutine, it runs alongside the flight.
    """
    # the loop's own clock: virtual time under run_demo_loop, time.monotonic on a standard loop
    clock = SimClock(options.speedup, time_source=asyncio.get_running_loop().time)
    transport, base, urls = connection_plan(len(scenario.vehicles), options.flavour, options.link)
    emulator = Emulator(
        emulator_setups(scenario, options.home_alt_offsets_m),
        flavour=options.flavour,
        transport=transport,
        base_port=base,
        host=LOOPBACK,
        clock=clock,
        signing_key=options.signing_key,
        faults=options.faults,
        boot_time_s=options.boot_time_s,
        ref=(scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_m),
    )
    tlog = TlogWriter(run_dir.tlog_path(method))
    side: asyncio.Task[Any] | None = None
    station = flight_station(
        scenario,
        clock,
        options.flight,
        tlog=tlog,
        signing_key=options.signing_key,
        # command timeouts in the loop's own wall seconds: on a VirtualTimeLoop a retry then
        # never depends on how much CPU the process got
        wall_clock=asyncio.get_running_loop().time,
    )
    try:
        for url in urls:
            await station.add_link(url)
        await emulator.start()
        flight = SwarmFlight(
            scenario, method, station, options=options.flight, view=view, observer=observer
        )
        if on_emulator is not None:
            maybe = on_emulator(emulator, flight)
            if asyncio.iscoroutine(maybe):
                side = asyncio.create_task(maybe)
        result = await flight.run()
        result.record.extra["tlog"] = str(run_dir.tlog_path(method))
        result.record.extra["flavour"] = options.flavour
        result.record.extra["link_layout"] = options.link
        return result
    finally:
        if side is not None:
            side.cancel()
            with contextlib.suppress(BaseException):
                await side
        await station.close()
        await emulator.stop()
        tlog.close()
