"""The emulator: N vehicles, their links, one physics loop, telemetry, faults.

``Emulator`` is the library API used in-process by tests and ``gcs demo``; the ``sim-vehicle``
console script wraps it. One asyncio task runs everything: it steps the shared ``World`` at
``physics_hz`` simulated Hz, runs each autopilot's slow state machine at ``autopilot_hz``, and
after every physics step builds the telemetry due at that simulated instant, so message rates
and timestamps hold in simulated time; what a vehicle says during one wake-up leaves as one
batch (one datagram while it fits). The loop wakes once per physics step of simulated time
(10 ms wall at speedup 1, 2 ms at speedup 5), but never more often than
``MIN_LOOP_WALL_PERIOD_S`` of wall time; above that speedup it runs several physics steps per
wake-up, and incoming setpoints only take effect once per wake-up (a warning says so when that
is coarser than ``INPUT_HZ``). Incoming packets are handled as they arrive, and the replies
(ACKs, parameters) leave at once. This module builds and starts it; the loop is
``sim_vehicle_stub.emulator_loop``, the messages in and out ``sim_vehicle_stub.emulator_io``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import defaultdict

import numpy as np

from sim_vehicle_stub.autopilot import Autopilot, make_autopilot
from sim_vehicle_stub.emulator_io import COMPID
from sim_vehicle_stub.emulator_loop import EmulatorLoop, EmulatorStats
from sim_vehicle_stub.emulator_thread import EmulatorThread
from sim_vehicle_stub.endpoint import Encoder, Link
from sim_vehicle_stub.estimate import (
    ARDUPILOT_ESTIMATE,
    EXACT_ESTIMATE,
    PX4_ESTIMATE,
    EstimateModel,
)
from sim_vehicle_stub.faults import FaultConfig, LinkFaults
from sim_vehicle_stub.sockets import TcpLink, UdpLink
from sim_vehicle_stub.telemetry import TelemetryScheduler
from sim_vehicle_stub.vehicles import VehicleSetup, VehicleState
from sim_vehicle_stub.world import GeoRef, World
from swarm_base.clock import SimClock
from swarm_base.dynamics import VehicleModel

log = logging.getLogger("sim_vehicle_stub")

FLAVOURS = ("px4", "ardupilot")
TRANSPORTS = ("udp", "tcp", "shared-udp")
DEFAULT_BASE_PORT = {"udp": 14540, "tcp": 5760, "shared-udp": 14550}
DEFAULT_TRANSPORT = {"px4": "udp", "ardupilot": "tcp"}
# Realistic time from power-on until arming is allowed (EKF has a GPS position).
DEFAULT_BOOT_TIME_S = {"px4": 36.0, "ardupilot": 40.0}
# Estimate errors each flavour reports when noise is on (sim_vehicle_stub.estimate), as measured
# on each SITL: ArduPilot's noise and AMSL bias, PX4's relative-altitude bias and EKF origin.
ESTIMATE_MODELS: dict[str, EstimateModel] = {"px4": PX4_ESTIMATE, "ardupilot": ARDUPILOT_ESTIMATE}
TCP_PORT_STEP = 10  # ArduPilot SITL instance i listens on 5760 + 10 i
# Floor on the loop's wall period: at huge speedups the loop sub-steps instead of spinning.
MIN_LOOP_WALL_PERIOD_S = 0.002
# Setpoint streams run at 20-50 Hz; the loop should apply inputs at least this often (sim Hz).
INPUT_HZ = 50.0


def _checked_transport(
    vehicles: list[VehicleSetup],
    flavour: str,
    transport: str | None,
    signing_key: bytes | None,
    physics_hz: float,
    min_loop_wall_s: float,
) -> str:
    """Refuse ``Emulator`` options that cannot work (ValueError); return the transport, the
    flavour's default when None. The port range is checked once the base port is known."""
    if flavour not in FLAVOURS:
        raise ValueError(f"flavour must be one of {FLAVOURS}, got {flavour!r}")
    transport = transport or DEFAULT_TRANSPORT[flavour]
    if transport not in TRANSPORTS:
        raise ValueError(f"transport must be one of {TRANSPORTS}, got {transport!r}")
    if not vehicles:
        raise ValueError("at least one vehicle is needed")
    sysids = [v.sysid for v in vehicles]
    if len(set(sysids)) != len(sysids):
        raise ValueError("vehicle sysids must be unique")
    if signing_key is not None and len(signing_key) != 32:
        raise ValueError("signing_key must be 32 bytes")
    if physics_hz < 100.0:
        raise ValueError("physics_hz must be >= 100")
    if not min_loop_wall_s > 0:
        raise ValueError("min_loop_wall_s must be > 0")
    return transport


class Emulator(EmulatorLoop):
    """N emulated PX4 or ArduPilot vehicles on loopback. Use ``async with`` or start/stop."""

    def __init__(
        self,
        vehicles: list[VehicleSetup],
        flavour: str = "px4",
        transport: str | None = None,
        base_port: int | None = None,
        host: str = "127.0.0.1",
        local_base_port: int | None = None,
        clock: SimClock | None = None,
        signing_key: bytes | None = None,
        faults: FaultConfig | None = None,
        boot_time_s: float | None = None,
        physics_hz: float = 100.0,
        autopilot_hz: float = 20.0,
        model: VehicleModel | None = None,
        ref: tuple[float, float, float] | None = None,
        min_loop_wall_s: float = MIN_LOOP_WALL_PERIOD_S,
        estimate_noise: bool = True,
        seed: int = 0,
        coalesce: bool = False,
    ) -> None:
        """Build (not start) the emulator.

        flavour: "px4" or "ardupilot". transport: "udp" (PX4 style: vehicle i sends to
        host:base_port+i from local port local_base_port+i, or an OS-chosen port), "tcp"
        (ArduPilot style: vehicle i listens on host:base_port+10*i) or "shared-udp" (all
        vehicles on one socket sending to host:base_port). Defaults follow the flavour.
        boot_time_s: seconds after start before arming is allowed (None = realistic
        default: 36 s PX4, 40 s ArduPilot). signing_key: 32 bytes enables MAVLink 2 signing.
        ref: (lat, lon, alt) anchor of the truth ENU frame (default: first vehicle's home).
        min_loop_wall_s: the shortest wall time between two wake-ups of the main loop.
        estimate_noise: report the state as a real EKF does (ArduPilot: velocity noise of
        ~2.4 cm/s, a few cm of position wander, AMSL altitude +0.1 m; PX4: relative altitude
        -0.155 m and LOCAL_POSITION_NED from an EKF origin ~1.6 m above home, HOME_POSITION
        x/y/z saying where home is in it); False gives exact telemetry for tests that need it.
        seed: makes that noise repeatable.
        coalesce: "shared-udp" only: each wake-up's telemetry of all vehicles shares datagrams
        of up to 1400 bytes, as a router or mesh radio that batches would deliver it.
        """
        transport = _checked_transport(
            vehicles, flavour, transport, signing_key, physics_hz, min_loop_wall_s
        )
        self.setups = list(vehicles)
        self._sysids = np.array([v.sysid for v in self.setups], dtype=np.int64)
        self.flavour = flavour
        self.transport = transport
        self.base_port = DEFAULT_BASE_PORT[transport] if base_port is None else base_port
        n = len(vehicles)
        last_port = self.base_port + (TCP_PORT_STEP * (n - 1) if transport == "tcp" else n - 1)
        if transport != "shared-udp" and not (self.base_port > 0 and last_port <= 65535):
            raise ValueError(f"ports {self.base_port}..{last_port} do not fit in 1..65535")
        self.host = host
        self.local_base_port = local_base_port
        self.clock = clock or SimClock()
        self.signing_key = signing_key
        self.faults = faults or FaultConfig()
        self.boot_time_s = DEFAULT_BOOT_TIME_S[flavour] if boot_time_s is None else boot_time_s
        self.physics_dt = 1.0 / physics_hz
        self.min_loop_wall_s = min_loop_wall_s
        self.autopilot_every = max(1, round(physics_hz / autopilot_hz))
        self.model = model
        self.ref = ref
        self.estimate_model = ESTIMATE_MODELS[flavour] if estimate_noise else EXACT_ESTIMATE
        self.seed = seed
        if coalesce and transport != "shared-udp":
            raise ValueError("coalesce needs the shared-udp transport (one socket for all)")
        self.coalesce = coalesce
        self.world: World | None = None
        self.autopilots: list[Autopilot] = []
        self.by_sysid: dict[int, Autopilot] = {}
        self.encoders: list[Encoder] = []
        self.links: list[Link] = []
        self.link_of: list[Link] = []
        self.telemetry: TelemetryScheduler | None = None
        self.stats = EmulatorStats()
        self._task: asyncio.Task[None] | None = None
        self._running = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self.handler_errors = 0

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        """Bind the sockets and start the vehicles (boot time starts now)."""
        self._loop = asyncio.get_running_loop()
        now = self.clock.now()
        homes = np.array([[v.lat_deg, v.lon_deg, v.alt_m] for v in self.setups])
        ref = GeoRef(*(self.ref or homes[0]))
        self.world = World(
            ref,
            homes,
            np.array([v.battery_pct for v in self.setups]),
            np.radians([v.heading_deg for v in self.setups]),
            self.model,
            estimate=self.estimate_model,
            seed=self.seed,
        )
        self.world.time_s = now
        n = len(self.setups)
        self.telemetry = TelemetryScheduler(n, self.flavour, now)
        for i, setup in enumerate(self.setups):
            ap = make_autopilot(
                self.flavour, i, setup.sysid, self.world, self.telemetry, now, self.boot_time_s
            )
            self.autopilots.append(ap)
            self.by_sysid[setup.sysid] = ap
            self.encoders.append(Encoder(setup.sysid, COMPID, self.signing_key))
        self._build_links()
        for link in self.links:
            link.setpoint_fields = self._setpoint_fields
        try:
            for link in self.links:
                await link.open()
        except OSError:
            for link in self.links:
                link.close()
            raise
        self.stats = EmulatorStats(
            started_sim_s=now, started_wall_s=time.monotonic(), started_cpu_s=time.process_time()
        )
        self._warn_if_coarse()
        self._running = True
        self._task = asyncio.create_task(self._run(), name="sim-vehicle-loop")

    def _warn_if_coarse(self) -> None:
        period = self.loop_sim_period_s()
        if period > 1.0 / INPUT_HZ + 1e-9:
            log.warning(
                "speedup %g: the loop wakes every %.0f ms of simulated time (wall floor %.1f ms);"
                " physics keeps %.0f Hz in sub-steps and telemetry keeps its simulated rates,"
                " but setpoints and commands take effect only every %.0f ms and telemetry"
                " leaves in bursts (below %.0f Hz of input updates)",
                self.clock.speedup,
                period * 1e3,
                self.min_loop_wall_s * 1e3,
                1.0 / self.physics_dt,
                period * 1e3,
                INPUT_HZ,
            )

    async def stop(self) -> None:
        """Stop the loop and close every socket."""
        self._running = False
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        for link in self.links:
            await link.aclose()

    async def __aenter__(self) -> Emulator:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    def run_in_thread(self) -> EmulatorThread:
        """Run this emulator on its own event loop in a daemon thread; returns once bound."""
        runner = EmulatorThread(self)
        runner.start()
        return runner

    # ------------------------------------------------------------------ wiring

    def _build_links(self) -> None:
        n = len(self.setups)
        if self.transport == "shared-udp":
            bind_port = 0 if self.local_base_port is None else self.local_base_port
            link = UdpLink(
                0,
                [s.sysid for s in self.setups],
                self.clock,
                LinkFaults(self.faults, 0),
                self.signing_key,
                self._dispatch,
                bind=(self.host, bind_port),
                remote=(self.host, self.base_port),
            )
            self.links = [link]
            self.link_of = [link] * n
            return
        for i, setup in enumerate(self.setups):
            common = (i, [setup.sysid], self.clock, LinkFaults(self.faults, i), self.signing_key)
            if self.transport == "udp":
                local = 0 if self.local_base_port is None else self.local_base_port + i
                link: Link = UdpLink(
                    *common,
                    self._dispatch,
                    bind=(self.host, local),
                    remote=(self.host, self.base_port + i),
                )
            else:
                link = TcpLink(
                    *common, self._dispatch, bind=(self.host, self.base_port + TCP_PORT_STEP * i)
                )
            self.links.append(link)
            self.link_of.append(link)

    # ------------------------------------------------------------------ inspection

    def autopilot(self, sysid: int) -> Autopilot:
        return self.by_sysid[sysid]

    def state(self, sysid: int) -> VehicleState:
        """Ground truth of vehicle ``sysid`` (thread-safe enough for test assertions)."""
        assert self.world is not None, "emulator not started"
        ap = self.by_sysid[sysid]
        i = ap.index
        f = self.world.fleet
        p = f.p[i].copy()
        v = f.v[i].copy()
        d = p - self.world.home_enu[i]
        lat, lon, alt = self.world.geodetic()
        return VehicleState(
            sysid=sysid,
            position_enu=(float(p[0]), float(p[1]), float(p[2])),
            position_from_home_ned=(float(d[1]), float(d[0]), float(-d[2])),
            velocity_enu=(float(v[0]), float(v[1]), float(v[2])),
            lat_deg=float(lat[i]),
            lon_deg=float(lon[i]),
            alt_m=float(alt[i]),
            armed=ap.armed,
            landed=ap.landed,
            mode=ap.mode_name(),
            custom_mode=ap.custom_mode,
            phase=ap.phase.value,
            failsafe=ap.failsafe,
            battery_pct=float(f.battery[i]),
        )

    def states(self) -> list[VehicleState]:
        return [self.state(s.sysid) for s in self.setups]

    def addresses(self) -> dict[int, tuple[str, int]]:
        """sysid -> local (host, port) each vehicle's link is bound to / listens on."""
        return {s.sysid: self.link_of[i].address for i, s in enumerate(self.setups)}

    def link(self, sysid: int) -> Link:
        return self.link_of[self.by_sysid[sysid].index]

    def counters(self) -> dict[str, int]:
        """Link counters summed over every link."""
        total: dict[str, int] = defaultdict(int)
        for link in self.links:
            for name, value in vars(link.counters).items():
                if isinstance(value, int):
                    total[name] += value
        return dict(total)

    # ------------------------------------------------------------------ benchmark figures

    def measured_rates(self) -> dict[str, float]:
        """Physics Hz and telemetry messages/s reached so far (simulated seconds)."""
        sim_elapsed = max(1e-9, self.clock.now() - self.stats.started_sim_s)
        wall = max(1e-9, time.monotonic() - self.stats.started_wall_s)
        cpu = time.process_time() - self.stats.started_cpu_s
        return {
            "sim_elapsed_s": sim_elapsed,
            "physics_hz": self.stats.physics_steps / sim_elapsed,
            "telemetry_msgs_per_s": self.stats.telemetry_messages / sim_elapsed,
            "skipped_sim_s": self.stats.skipped_sim_s,
            "cpu_pct": 100.0 * cpu / wall,
        }
